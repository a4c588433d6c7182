rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data: null
  duration:
    nanoseconds: 2040000000
  files:
  - duration:
      nanoseconds: 2040000000
    message_count: 145
    path: w2_mcap_jpeg.mcap
    starting_time:
      nanoseconds_since_epoch: 1699999999981000000
  message_count: 145
  relative_file_paths:
  - w2_mcap_jpeg.mcap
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
  - message_count: 11
    topic_metadata:
      name: /action
      offered_qos_profiles: ''
      serialization_format: cdr
      type: std_msgs/msg/Float64MultiArray
      type_description_hash: 
        RIHS01_1025ddc6b9552d191f89ef1a8d2f60f3d373e28b283d8891ddcc974e8c55397f
  - message_count: 31
    topic_metadata:
      name: /camera/color/image_raw/compressed
      offered_qos_profiles: ''
      serialization_format: cdr
      type: sensor_msgs/msg/CompressedImage
      type_description_hash: 
        RIHS01_15640771531571185e2efc8a100baf923961a4d15d5569652e6cb6691e8e371a
  version: 8
