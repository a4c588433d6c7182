rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data: null
  duration:
    nanoseconds: 2200000000
  files:
  - duration:
      nanoseconds: 2200000000
    message_count: 271
    path: w2_sqlite3_shared_joint_states.db3
    starting_time:
      nanoseconds_since_epoch: 1699999999908000000
  message_count: 271
  relative_file_paths:
  - w2_sqlite3_shared_joint_states.db3
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1699999999908000000
  storage_identifier: sqlite3
  topics_with_message_count:
  - message_count: 229
    topic_metadata:
      name: /joint_states
      offered_qos_profiles: ''
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  - message_count: 21
    topic_metadata:
      name: /action
      offered_qos_profiles: ''
      serialization_format: cdr
      type: std_msgs/msg/Float64MultiArray
      type_description_hash: 
        RIHS01_1025ddc6b9552d191f89ef1a8d2f60f3d373e28b283d8891ddcc974e8c55397f
  - message_count: 21
    topic_metadata:
      name: /camera/color/image_raw
      offered_qos_profiles: ''
      serialization_format: cdr
      type: sensor_msgs/msg/Image
      type_description_hash: 
        RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47
  version: 8
