# Parameters of the g3t_ros nodes with their defaults (ros2 run ... --ros-args --params-file config/g3t.yaml).
# Descriptions: `g3t_ros/ros/params.py` (also shown by `ros2 param describe`).  The inputs of
# inference_node are the relative topics image, depth, camera_info and imu (TUM names by default;
# remap with -r image:=/my/camera/image_raw).
inference_node:
  ros__parameters:
    # Chunk backend: rgbd (depth + accelerometer + visual odometry), g3t or vggt (network, needs
    # backend_params.checkpoint), or module:Class of a g3t_ros.backends.Backend subclass.
    backend: "rgbd"
    # JSON object of keyword arguments for the backend, e.g. {"checkpoint": "/path/model.pt", "device":
    # "cuda"}.
    backend_params: "{}"
    # Keyframes per sequential chunk.
    chunk_size: 25
    # Keyframes shared by consecutive chunks (used to align them).
    overlap: 7
    # Use every k-th image as a keyframe (0: one whenever keyframe_interval_s of stamps passed); the others
    # are not decoded.
    keyframe_every: 0
    # With keyframe_every 0: seconds of image stamps between keyframes (every 5th image at 30 Hz, every 2nd
    # at 10 Hz).
    keyframe_interval_s: 0.15
    # A sequential chunk with fewer than ceil(this x chunk_size) keyframes left (keyframes without depth /
    # intrinsics, or that the backend cannot track, are left out) is skipped and counted.
    min_chunk_fraction: 0.3
    # Detect loops and predict loop chunks.
    loops: true
    # Keyframes taken around each end of a detected loop.
    loop_chunk_size: 3
    # Minimum keyframe distance between the two ends of a loop.
    loop_min_gap_keyframes: 30
    # Appearance cosine similarity that makes a loop candidate.
    loop_similarity_threshold: 0.5
    # raw: sensor_msgs/Image on `image`; compressed: sensor_msgs/CompressedImage (JPEG/PNG) on `image`.
    image_transport: "raw"
    # Subscribe to `depth` (sensor_msgs/Image 32FC1 metres or 16UC1 millimetres, registered to the colour
    # image).
    use_depth: true
    # Subscribe to `imu` (sensor_msgs/Imu); its accelerometer gives gravity.
    use_imu: true
    # QoS of the input subscriptions: sensor_data (best effort, keep last), reliable (keep last: the
    # oldest unread sample is overwritten when the node falls behind) or lossless (reliable + keep all: a
    # reliable publisher such as the bag player waits for the node).
    input_qos: "sensor_data"
    # History depth of the sensor_data / reliable input subscriptions (IMU: at least 500, 1 s at 500 Hz).
    input_qos_depth: 10
    # Largest |depth stamp - image stamp| for a depth image to pair with a colour image.
    depth_tolerance_s: 0.02
    # Accelerometer samples within +- this window of the image stamp are averaged.
    imu_window_s: 0.05
    # An image waits for its depth / IMU as long as those streams deliver (their stamps decide); once a
    # stream has been quiet for this many wall-clock seconds, the image is used without it (counted).
    pairing_timeout_s: 0.5
    # `~/flush` first waits until no input arrived for this many seconds (at most pairing_timeout_s), so
    # that messages still in flight complete the pending images; 0 = flush at once (a caller that knows
    # every message arrived, as `g3t replay` does).
    flush_quiet_s: 0.3
    # Camera preset (freiburg1, freiburg2, freiburg3, g3t_synth) or the path of a camera.yaml: its intrinsics
    # (unless `intrinsics` is set), lens distortion, accelerometer mounting and rolling shutter for the backend
    # (unless backend_params sets them). Empty: K and distortion from `camera_info`.
    camera: ""
    # Colour camera [fx, fy, cx, cy] in pixels (pinhole); all zeros = from `camera` or `camera_info`.
    intrinsics: [0.0, 0.0, 0.0, 0.0]
    # Skip (and count) images while no intrinsics are known.
    require_intrinsics: true
    # Bounded keyframe queue between the callbacks and the worker thread; when full the oldest queued
    # keyframe is dropped and counted.
    queue_size: 40
    # Memory budget of the compressed keyframe archive loop chunks are built from; over it, old keyframes are
    # thinned evenly (every 2nd, 4th, ... kept); 0 = keep all.
    archive_max_mb: 256.0
    # Publish every n-th pixel (rows and columns) of the chunk pointmaps.
    transport_stride: 4
    # header.frame_id of /g3t/camera_to_gravity.
    gravity_frame_id: "g3t_gravity"
    # Chunks kept by the RELIABLE + TRANSIENT_LOCAL chunk publishers and sent again to a subscriber that
    # (re)joins, e.g. a restarted mapper (about 9.6 MB each for 25 frames of 640x480 at transport_stride 4).
    chunk_history: 20
    # Directory for the node's resume point (next chunk id and the overlap keyframes of the last chunk,
    # written atomically after every chunk); a restarted node goes on from it. Empty: off.
    state_dir: ""
mapper_node:
  ros__parameters:
    # Pose graph: ga (Sim_y(3), 5 DoF, GA-Procrustes), sim3 (Sim(3), 7 DoF, Procrustes) or auto (ga for
    # gravity chunks, sim3 for camera chunks).
    mode: "auto"
    # Hold every chunk's scale at 1: true, false, or auto (for metric chunks).
    fix_scale: "auto"
    # Voxel edge of the fused map (map metres).
    voxel_size: 0.02
    # A pixel enters the map when conf > max(map_conf_min, map_conf_rel x median conf).
    map_conf_rel: 0.5
    # Absolute confidence floor for map pixels.
    map_conf_min: 0.0
    # Pixel-grid subsampling of the *received* pointmaps for alignment; 1 with the inference node's
    # transport_stride 4 aligns on the pixels the offline mapper (align_stride 4) uses.
    align_stride: 1
    # Memory budget (MiB) of the stored alignment pointmaps; over it, old chunks are thinned (duplicate
    # frames, then pixels, then frames; counted); 0 = keep all.
    align_store_max_mb: 256.0
    # Alignment keeps pixels with conf above this fraction of the median.
    align_conf_rel: 0.1
    # Huber threshold of the IRLS alignment (metres; the chunk's own units for non-metric backends).
    align_huber_delta: 0.1
    # Fewest valid shared points for an alignment to be accepted.
    align_min_points: 200
    # Smallest inlier fraction for an alignment to be accepted.
    align_min_inlier_fraction: 0.3
    # Largest residual RMS / point spread for an alignment to be accepted.
    align_max_residual_rel: 0.1
    # Translation of a chunk alignment: points (the points' centroid, the paper's Algorithm 1/2) or
    # cameras (the centre of the shared cameras, so a gravity tilt between chunks pivots about the
    # cameras; for cameras that mostly rotate in place).
    align_translation: points
    # Smallest edge noise sigma of the pose graph.
    sigma_floor: 0.001
    # Point count at which an edge gets its diagnostic sigma.
    sigma_reference_points: 1000
    # Robust kernel of edges touching a loop chunk (a GTSAM M-estimator name).
    loop_kernel: "cauchy"
    # Parameter of the loop kernel (whitened units).
    loop_kernel_param: 3.0
    # Full batch Levenberg-Marquardt after a chunk that adds a loop edge.
    batch_after_loop: true
    # Prior sigma anchoring a new, disconnected segment.
    segment_anchor_sigma: 1.0
    # iSAM2 relinearisation threshold.
    relinearize_threshold: 0.01
    # Levenberg-Marquardt iterations of a batch solve.
    batch_max_iterations: 30
    # frame_id of /g3t/map, /g3t/path and /g3t/pose (z-up).
    map_frame_id: "map"
    # Directory that ~/save_map writes map.ply, trajectory.txt, chunks.json and the mapper state (state/)
    # to.
    save_dir: "g3t_map"
    # Publish /g3t/map after every n-th mapped chunk (and after every loop chunk).
    map_every: 1
    # Bounded queue of received chunks waiting for the mapper; when full the oldest is dropped and
    # counted.
    queue_size: 100
    # Seconds a chunk's points / poses / info wait for the other parts before they are discarded
    # (counted).
    pairing_timeout_s: 10.0
    # Directory of the crash-safe state: every received chunk is journaled on arrival and the mapper is
    # snapshotted every snapshot_every chunks (atomic writes). Empty: off.
    state_dir: ""
    # With state_dir: start from the state found there (false: clear it first).
    resume: true
    # With state_dir: write a mapper snapshot after every n-th chunk (a restart replays at most about 2 n
    # journaled chunks).
    snapshot_every: 10
