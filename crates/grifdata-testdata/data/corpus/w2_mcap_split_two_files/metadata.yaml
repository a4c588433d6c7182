rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data: null
  duration:
    nanoseconds: 2040000000
  files:
  - duration:
      nanoseconds: 1000000000
    message_count: 72
    path: w2_mcap_split_two_files_0.mcap
    starting_time:
      nanoseconds_since_epoch: 1699999999981000000
  - duration:
      nanoseconds: 1020000000
    message_count: 74
    path: w2_mcap_split_two_files_1.mcap
    starting_time:
      nanoseconds_since_epoch: 1700000001001000000
  message_count: 146
  relative_file_paths:
  - w2_mcap_split_two_files_0.mcap
  - w2_mcap_split_two_files_1.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1699999999981000000
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 103
    topic_metadata:
      name: /joint_states
      offered_qos_profiles: ''
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  - message_count: 21
    topic_metadata:
      name: /cmd_vel
      offered_qos_profiles: ''
      serialization_format: cdr
      type: geometry_msgs/msg/TwistStamped
      type_description_hash: 
        RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64
  - message_count: 21
    topic_metadata:
      name: /camera/color/image_raw/compressed
      offered_qos_profiles: ''
      serialization_format: cdr
      type: sensor_msgs/msg/CompressedImage
      type_description_hash: 
        RIHS01_15640771531571185e2efc8a100baf923961a4d15d5569652e6cb6691e8e371a
  - message_count: 1
    topic_metadata:
      name: /task/instruction
      offered_qos_profiles: ''
      serialization_format: cdr
      type: std_msgs/msg/String
      type_description_hash: 
        RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18
  version: 8
