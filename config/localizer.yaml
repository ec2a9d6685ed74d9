# Defaults for the `localizer` node (docs/ros_node.md, "Parameters").
#   ros2 run acesel_ros localizer --ros-args --params-file config/localizer.yaml -p map_path:=scene.acesel
# The key below matches a node named `localizer` in the root namespace; for a namespaced node use
# `/**:` or `/<namespace>/localizer:` (launch/localizer.launch.py reads this file for any namespace).
localizer:
  ros__parameters:
    map_path: ""              # required: map file or site folder written by `acesel-map`
    encoder_path: ""          # "" = the encoder the map was made with (bundled weights)
    map_frame: map            # frame_id of published poses
    min_inliers: 100          # frames with fewer RANSAC inliers are not published
    device: auto              # auto | cpu | cuda
    max_rate_hz: 5.0          # images arriving faster are dropped (0 = no limit)
    image_height: 0           # height the network runs at; 0 = the height the map was trained at
    image_transport: raw      # raw: sensor_msgs/Image on `image`; compressed: `image/compressed`
    # QoS of image + camera_info: auto (reliable when all publishers are, else best effort),
    # sensor_data (best effort) or reliable; qos_overrides.<topic>.subscription.* win
    image_qos: auto
    # Camera-to-base extrinsic: camera_to_base is the camera optical frame's pose in base_frame.
    # base_frame "" = publish the camera optical frame itself.
    base_frame: ""
    camera_to_base: [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]  # x, y, z, qw, qx, qy, qz
    # Lifecycle: true = configure + activate at start-up (exit 2 if that fails);
    # false = stay unconfigured for a lifecycle manager (nav2_lifecycle_manager).
    autostart: true
    # Nav2 hand-off on `initialpose` (base_frame's pose; needs base_frame):
    publish_initialpose: false  # also the first confident pose after each activation
    relocalize_timeout_s: 5.0   # ~/relocalize waits this long for a pose that passes the gate
    # The acesel map frame's pose in map_frame (x, y, z, qw, qx, qy, qz) and its scale
    # (map_frame metres per map unit), applied to every output pose; see `acesel-align`.
    map_alignment: [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]
    map_alignment_scale: 1.0
    # Covariance for a filter: the solver's sigma^2 (J^T J)^-1 times covariance_scale, then
    # each diagonal standard deviation raised to at least its floor.
    covariance_scale: 1.0
    min_position_std_m: 0.0
    min_rotation_std_deg: 0.0
    # Sequence gate (off by default): accept frames down to gate_min_inliers when they agree
    # with the track; hold a jump until gate_confirm_frames consecutive frames agree.
    gate_min_inliers: 0         # 0 = off
    gate_max_jump_m: 0.5        # per second elapsed (at least one second's worth)
    gate_max_jump_deg: 10.0     # per second elapsed (at least one second's worth)
    gate_confirm_frames: 0      # 0 = publish jumps at once
    # A site as map_path: cells held in memory (least recently used freed), cells per query,
    # how far around a cell's mapping cameras the prior may lie for the cell to be tried, and
    # the inliers of a pose that ends a query before the other chosen cells run.
    site_max_loaded_cells: 4
    site_cells_per_query: 2
    site_prior_margin_m: 1.0    # metres
    site_stop_inliers: 200
    site_cells_per_frame: 1     # 0: no limit per frame
    site_cell_heads: false      # true: a cell whose memory finds no pose runs its heads too
