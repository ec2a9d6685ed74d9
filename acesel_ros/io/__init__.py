"""Message fields -> numpy: images, depth, camera calibration, poses and stamps.

Pure numpy/OpenCV (never rclpy). Every function reads message *fields*, so it takes a message
deserialised by `rosbags` (bag input) and an rclpy message object (the node) alike. Errors are
`DecodeError`, one line naming the field.
"""
