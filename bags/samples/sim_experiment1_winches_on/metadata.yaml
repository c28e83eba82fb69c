rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: 32980000000
  starting_time:
    nanoseconds_since_epoch: 1767225600005100000
  message_count: 9900
  topics_with_message_count:
  - topic_metadata:
      name: /sam/winch/joint_states
      type: sensor_msgs/msg/JointState
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 10
        reliability: reliable
        durability: volatile
        deadline:
          sec: 0
          nsec: 0
        lifespan:
          sec: 0
          nsec: 0
        liveliness: automatic
        liveliness_lease_duration:
          sec: 0
          nsec: 0
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
    message_count: 1650
  - topic_metadata:
      name: /sam/platform/reference
      type: sam_msgs/msg/PlatformReference
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 10
        reliability: reliable
        durability: volatile
        deadline:
          sec: 0
          nsec: 0
        lifespan:
          sec: 0
          nsec: 0
        liveliness: automatic
        liveliness_lease_duration:
          sec: 0
          nsec: 0
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_b1f5c1480363121971fd8e743b914d08f0438d04681adc68ac4a2c09af463d2f
    message_count: 1650
  - topic_metadata:
      name: /sam/arm/joint_states
      type: sensor_msgs/msg/JointState
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 10
        reliability: reliable
        durability: volatile
        deadline:
          sec: 0
          nsec: 0
        lifespan:
          sec: 0
          nsec: 0
        liveliness: automatic
        liveliness_lease_duration:
          sec: 0
          nsec: 0
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
    message_count: 1650
  - topic_metadata:
      name: /sam/platform/imu
      type: sensor_msgs/msg/Imu
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 10
        reliability: reliable
        durability: volatile
        deadline:
          sec: 0
          nsec: 0
        lifespan:
          sec: 0
          nsec: 0
        liveliness: automatic
        liveliness_lease_duration:
          sec: 0
          nsec: 0
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_7d9a00ff131080897a5ec7e26e315954b8eae3353c3f995c55faf71574000b5b
    message_count: 1650
  - topic_metadata:
      name: /sam/wbc/state
      type: sam_msgs/msg/WbcState
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 10
        reliability: reliable
        durability: volatile
        deadline:
          sec: 0
          nsec: 0
        lifespan:
          sec: 0
          nsec: 0
        liveliness: automatic
        liveliness_lease_duration:
          sec: 0
          nsec: 0
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_96966ac60fc6bb425f6a3d223a09701b16b6c9b655e087072de7cb2c208f5c55
    message_count: 1650
  - topic_metadata:
      name: /sam/sim/ground_truth
      type: sam_msgs/msg/SimGroundTruth
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 10
        reliability: reliable
        durability: volatile
        deadline:
          sec: 0
          nsec: 0
        lifespan:
          sec: 0
          nsec: 0
        liveliness: automatic
        liveliness_lease_duration:
          sec: 0
          nsec: 0
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_092dde6aed7abd530e7dbc7e476548555d3f9b52ce8a51e7b6fca76bcaf7afe7
    message_count: 1650
  compression_format: ''
  compression_mode: ''
  relative_file_paths:
  - sim_experiment1_winches_on_0.mcap
  files:
  - path: sim_experiment1_winches_on_0.mcap
    starting_time:
      nanoseconds_since_epoch: 1767225600005100000
    duration:
      nanoseconds: 32980000000
    message_count: 9900
  custom_data:
    generator: python -m sam_bags.sim_samples
    scenario: experiment 1 (lateral trajectory)
    winches: 'on'
    link: can
    source_commit: dc0722a
  ros_distro: jazzy
