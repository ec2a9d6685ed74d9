# Defaults for the `localizer` node (SPEC §5).
#   ros2 run acesel_ros localizer --ros-args --params-file config/localizer.yaml -p map_path:=scene.acesel
localizer:
  ros__parameters:
    map_path: ""              # required: map file written by `acesel-map`
    encoder_path: ""          # "" = the encoder the map was made with (bundled weights)
    map_frame: map            # frame_id of published poses
    min_inliers: 100          # frames with fewer RANSAC inliers are not published
    device: auto              # auto | cpu | cuda
    max_rate_hz: 5.0          # images arriving faster are dropped (0 = no limit)
    publish_initialpose: false  # also publish the first confident pose on /initialpose (transient local)
    image_height: 0           # height the network runs at; 0 = the height the map was trained at
    image_transport: raw      # raw: sensor_msgs/Image on `image`; compressed: `image/compressed`
    # Camera-to-base extrinsic: camera_to_base is the camera optical frame's pose in base_frame.
    # base_frame "" = publish the camera optical frame itself.
    base_frame: ""
    camera_to_base: [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]  # x, y, z, qw, qx, qy, qz
