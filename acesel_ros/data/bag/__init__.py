"""Mapping frames from a ROS bag (rosbag2 sqlite3/mcap folder or file, or ROS 1 .bag).

Reads images (sensor_msgs/Image or CompressedImage), intrinsics (CameraInfo or given), camera
poses (a pose topic, or the TF chain between two frames) and optional aligned depth, with
`rosbags` only (no rclpy). One pass over the bag keeps stamps and message references; pixels
are read back when a frame's `load_image()` is called. Message decoding is acesel_ros.io's.

    options.py   BagSource: what to read, and its checks
    source.py    recognising and opening a bag; bag-library failures as one-line errors
    store.py     MsgRef and BagMessageStore: re-reading one message on demand
    topics.py    message type names; checking the topics against the bag (TopicPlan)
    scan.py      the one pass: typed records of images, depth, camera info, poses, TF
    tf_buffer.py TF tree and pose track with interpolation
    poses.py     the pose source (topic or TF chain) as one lookup
    calibration.py  the camera of each image: nearest CameraInfo, or given intrinsics
    keyframes.py frame thinning by motion, and an even cap
    loaders.py   lazy, picklable image and depth loaders
    assemble.py  frames and the summary from a scan
    reader.py    read_bag_frames: all of the above in order
"""
