rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: 119995416647
  starting_time:
    nanoseconds_since_epoch: 1700000000009630543
  message_count: 31200
  topics_with_message_count:
  - message_count: 24000
    topic_metadata:
      name: /imu
      type: sensor_msgs/msg/Imu
      serialization_format: cdr
      offered_qos_profiles: []
      type_description_hash: ''
  - message_count: 7200
    topic_metadata:
      name: /ground_truth/pose
      type: geometry_msgs/msg/PoseStamped
      serialization_format: cdr
      offered_qos_profiles: []
      type_description_hash: ''
  compression_format: ''
  compression_mode: ''
  relative_file_paths:
  - demo.mcap
  files:
  - path: demo.mcap
    starting_time:
      nanoseconds_since_epoch: 1700000000009630543
    duration:
      nanoseconds: 119995416647
    message_count: 31200
  custom_data: {}
  ros_distro: inertial_odometry
