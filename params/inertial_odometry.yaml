# Parameters of the inertial_odometry node and of `inertial_odometry replay/eval --params`.
# These are the built-in defaults; a test keeps this file and the code in step.
inertial_odometry:
  ros__parameters:
    # Velocity source: zero (stand still), pdr (steps x 0.67 m), or a network: ronin-resnet,
    # res2net-cbam (the paper's), ronin-lstm, ronin-tcn or ionet (the paper's baselines).
    # ronin-resnet is the default: it measures best on val (see README).
    method: ronin-resnet
    pipeline:
      rate_hz: 200.0      # model rate the IMU is resampled to
      window: 200         # samples per window (1 s)
      stride: 10          # samples between outputs: 20 Hz odometry
      max_gap: 0.25       # s; a longer hole in IMU stamps restarts the window, position holds
      batch: 1            # windows per network call (replay/eval use --batch, default 64)
      # Orientation: message (the Imu's; samples without one dropped), ahrs (the built-in 6-axis
      # AHRS always) or auto (the AHRS for the first 3 s while the message's may be settling, then
      # the message's in the AHRS's yaw until one says it has none, then the AHRS).
      orientation_source: auto
      ahrs:                 # the built-in AHRS (ahrs, and auto's first seconds)
        gain: 0.5           # 1/s, pulling the tilt towards gravity
        settle_gain: 10.0   # 1/s, while it settles: the first settle_time s and after a hole
        settle_time: 2.0    # s
        rejection_deg: 10.0 # no correction while the specific force is further off gravity
    pdr:
      step_length: 0.67   # m per step (the paper's baseline)
      peak_threshold: 0.5 # m/s^2 above gravity, after the low-pass
      min_step_interval: 0.3  # s
      lowpass_hz: 2.0
    output:
      odom_frame: odom
      base_frame: base_link
      path_max_poses: 1000
      path_publish_period: 1.0  # s of stream time
      # m/s per component of one window's error; 0: the source's measured error and drift
      # model (docs/node.md, Odometry covariance); > 0: this, with the messages taken as
      # independent
      velocity_std: 0.0
      publish_tf: false   # odom -> base_link on /tf (robot_localization usually publishes it)
      orientation_variance: [0.01, 0.01, 0.0]  # rad^2 roll, pitch, yaw at start (yaw then grows)
    weights:
      # Relative paths: under the working directory, $INERTIAL_ODOMETRY_HOME, PREFIX/share/inertial_odometry
      # beside an installed PREFIX/bin, or the source tree built from; the first that has the file.
      ronin_resnet: models/ronin-resnet.bpk
      res2net_cbam: models/res2net-cbam.bpk
      ronin_lstm: models/ronin-lstm.bpk
      ronin_tcn: models/ronin-tcn.bpk
      ionet: models/ionet.bpk
    node:
      imu_queue_depth: 200  # best-effort /imu subscription: 1 s at 200 Hz before a stall drops samples
      odom_queue_depth: 100 # reliable /odom publisher
      no_imu_warning_period: 5.0  # s without IMU before a warning (and /diagnostics ERROR)
      diagnostics_period: 1.0     # s between /diagnostics reports
      min_input_rate: 45.0        # IMU messages/s; fewer, and /diagnostics warns
      threads: 1                  # threads the network runs on (0: one per core); docs/node.md, Latency
      inputs: []                  # one namespace per phone (alice: alice/imu/data -> alice/odom); empty: one stream
      gather_time: 0.01           # s a due window waits for other streams' to share a batch; docs/node.md, Crowds
    inference:
      # auto: INERTIAL_ODOMETRY_KERNEL if set, else the fastest this CPU has (avx512, avx2,
      # portable); burn: burn's own modules (the reference, slower).
      kernel: auto
      # auto: bf16 products where AVX512_BF16 and the avx512 kernel run, else f32; bf16: those
      # products on every kernel (emulated, slower, where the CPU lacks them); f32.
      precision: auto
      yaw_ensemble: 4       # velocities averaged over the input turned by 360/N degree steps
      yaw_mode: cycle       # cycle: one turn a window, the last N averaged; each: N passes a window
