//! Our message structs and `.msg` texts against bags written by rosbags (the shared recordings).

use crate::common;

use inertial_odometry::bag::Bag;
use inertial_odometry::msgs::{Imu, PoseStamped, RosMessage};

fn roundtrip<M: RosMessage>(data: &[u8]) {
    let msg = M::from_cdr(data).expect("decode");
    assert_eq!(
        M::to_cdr(&msg),
        data,
        "{} re-encodes differently",
        M::TYPE_NAME
    );
}

#[test]
#[ignore = "full tier: ../shared/data"]
fn every_message_of_the_shared_bags_reencodes_byte_identically() {
    for path in common::val_bags() {
        let bag = Bag::open(&path).unwrap();
        let (mut imu, mut pose) = (0, 0);
        for m in bag.messages() {
            let m = m.unwrap();
            match m.type_name() {
                "sensor_msgs/msg/Imu" => {
                    roundtrip::<Imu>(&m.data);
                    imu += 1;
                }
                "geometry_msgs/msg/PoseStamped" => {
                    roundtrip::<PoseStamped>(&m.data);
                    pose += 1;
                }
                other => panic!("unexpected type {other}"),
            }
        }
        let declared = bag.topics().unwrap();
        assert_eq!(
            Some(imu),
            declared.iter().find(|t| t.name == "/imu").unwrap().count
        );
        assert!(pose > 6000, "{pose} poses in {}", path.display());
    }
}

#[test]
#[ignore = "full tier: ../shared/data"]
fn our_schemas_match_what_rosbags_wrote() {
    let bag = Bag::open(&common::val_bags()[0]).unwrap();
    let mut checked = 0;
    for m in bag.messages().take(200) {
        let m = m.unwrap();
        let schema = m.channel.schema.as_ref().unwrap();
        assert_eq!(schema.encoding, "ros2msg");
        let ours = match schema.name.as_str() {
            "sensor_msgs/msg/Imu" => Imu::schema(),
            "geometry_msgs/msg/PoseStamped" => PoseStamped::schema(),
            other => panic!("unexpected schema {other}"),
        };
        assert_eq!(String::from_utf8_lossy(&schema.data), ours);
        checked += 1;
    }
    assert_eq!(checked, 200);
}
