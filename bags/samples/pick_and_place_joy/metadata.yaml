rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: 33980000000
  starting_time:
    nanoseconds_since_epoch: 1767225600000150000
  message_count: 1700
  topics_with_message_count:
  - topic_metadata:
      name: /sam/joy
      type: sensor_msgs/msg/Joy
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
      type_description_hash: RIHS01_0d356c79cad3401e35ffeb75a96a96e08be3ef896b8b83841d73e890989372c5
    message_count: 1700
  compression_format: ''
  compression_mode: ''
  relative_file_paths:
  - pick_and_place_joy_0.mcap
  files:
  - path: pick_and_place_joy_0.mcap
    starting_time:
      nanoseconds_since_epoch: 1767225600000150000
    duration:
      nanoseconds: 33980000000
    message_count: 1700
  custom_data:
    description: synthetic pick-and-place teleoperation, Xbox layout (joy package)
    deadman_button: '4'
    generator: python -m sam_bags.samples
  ros_distro: jazzy
