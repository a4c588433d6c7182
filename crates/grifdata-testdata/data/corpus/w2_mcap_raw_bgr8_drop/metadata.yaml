rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data: null
  duration:
    nanoseconds: 2040000000
  files:
  - duration:
      nanoseconds: 2040000000
    message_count: 123
    path: w2_mcap_raw_bgr8_drop.mcap
    starting_time:
      nanoseconds_since_epoch: 1699999999981000000
  message_count: 123
  relative_file_paths:
  - w2_mcap_raw_bgr8_drop.mcap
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
  - message_count: 20
    topic_metadata:
      name: /wrist/image_raw
      offered_qos_profiles: ''
      serialization_format: cdr
      type: sensor_msgs/msg/Image
      type_description_hash: 
        RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47
  version: 8
