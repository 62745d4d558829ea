# Parameters of the gmmkvs_ros nodes: `ros2 run gmmkvs_ros <node> --ros-args --params-file gmmkvs.yaml`.
# Each node has its own section (no `/**:` wildcard, so `-p name:=value` on the command
# line still overrides these values). `ros2 param describe` shows ranges and meaning.

recorder:
  ros__parameters:
    joint_states_topic: /joint_states
    qos_reliability: reliable        # reliable | best_effort (match the publisher)
    qos_depth: 1000                  # deep queue: nothing dropped while a chunk is written
    joint_names: [shoulder_joint, upperArm_joint, foreArm_joint, wrist1_joint, wrist2_joint, wrist3_joint]
    demo_dir: ~/gmmkvs_demos         # every bag is written under this directory
    demo_name: ""                    # next bag's name relative to demo_dir; "" = <name_prefix>_NNNN
    name_prefix: demo
    segmentation: manual             # manual (~/start, ~/stop) | auto (joint speed)
    speed_threshold: 0.05            # rad/s, largest joint speed that counts as moving (auto)
    still_time: 0.6                  # s still before an auto demonstration ends
    min_duration: 1.0                # s; shorter auto segments (blips) are discarded
    pre_roll: 0.2                    # s of data kept from before the motion started (auto)
    max_duration: 600.0              # s; a recording is stopped and saved after this long
    gap_factor: 1.5                  # a stamp gap > gap_factor * median period counts as drops
    chunk_size: 32768                # bytes per MCAP chunk; a crash loses at most one chunk
    flush_period: 0.5                # s; a partly filled chunk is written out at least this often
    fsync: true                      # fsync after each chunk (crash-safe on power loss too)
    recover_on_start: true           # rebuild partial bags left by a crash at start-up
    status_period: 1.0               # s between /diagnostics and ~/status updates

sim_arm:
  ros__parameters:
    joint_names: [shoulder_joint, upperArm_joint, foreArm_joint, wrist1_joint, wrist2_joint, wrist3_joint]
    # Ready pose (rad): elbow bent, wrist2 at 90 deg; tool about (0.55, -0.12, 0.27) m,
    # manipulability 0.083 (all zeros is the stretched, singular pose: 1e-49).
    initial_positions: [0.0, -0.26, 1.74, 0.43, 1.57, 0.0]
    publish_rate: 200.0              # Hz of /joint_states (the AUBO driver's controller rate)
    joint_states_topic: /joint_states
    trajectory_topic: /joint_trajectory_controller/joint_trajectory
    # FollowJointTrajectory served like JTC's when control_msgs is importable
    action_name: /joint_trajectory_controller/follow_joint_trajectory
    path_tolerance: 0.0              # rad, default of every joint; 0 = not checked (JTC default)
    goal_tolerance: 0.0              # rad, default of every joint; 0 = not checked (JTC default)
    stopped_velocity_tolerance: 0.01 # rad/s at the goal (JTC default)
    goal_time: 0.0                   # s to settle after the last point; 0 = no limit (JTC default)
    fault_stalled_joint: ""          # fault injection: this joint freezes (see fault_stall_after)
    fault_stall_after: 0.0           # s into each motion when the stalled joint freezes
    fault_lagging_joint: ""          # fault injection: this joint follows fault_lag s late
    fault_lag: 0.0                   # s
    check_limits: true               # count/log samples outside the URDF limits
    hand_guided_bag: ""              # demonstration bag ~/hand_guide plays; "" = msg_samples/demos/demo_01
    hand_guided_speed: 1.0           # playback speed factor of the hand-guided demonstration
    hand_guided_approach_time: 0.0   # s to move to the demo's first pose; 0 = place it there at once
    hand_guided_hold_before: 0.5     # s still at the first pose before the drag starts
    hand_guided_hold_after: 1.0      # s still at the last pose before ~/hand_guide reports done

learner:
  ros__parameters:
    demo_dir: ~/gmmkvs_demos         # every bag under it is a demonstration (the recorder's demo_dir)
    # bag_paths: [/path/demo_01, /path/more_demos]   # bags/folders to use instead of demo_dir
    topic: /joint_states             # JointState topic inside the bags
    space: cartesian                 # cartesian (tool position, IK) | joint
    k_method: kvs                    # kvs (the paper's S_MP) | elbow | bic | fixed
    n_components: 7                  # k when k_method is fixed
    k_max: 15                        # k = 1..k_max is tried
    theta: auto                      # S_MP theta: auto or a positive number as text, e.g. "0.5"
    stabilize: true                  # rollouts provably converge to the target
    random_state: 0
    reg_covar: 1.0e-06               # EM covariance regularisation (raise if EM reports singular)
    tool_offset: [0.0, 0.0, 0.0]     # m, tool point in the flange frame
    model_path: ~/gmmkvs_models/skill.json   # written atomically after each training
    plot_dir: ""                     # PNG plots; "" = the model's folder
    write_plots: true
    min_demos: 1
    use_header_stamp: true           # JointState header stamps rather than bag receive times
    motion_threshold: 0.01           # rad; idle start/end samples within this are trimmed
    resample_rate: 100.0             # Hz common grid (0 = keep the recorded samples)
    smoothing_window: 0.0            # s of Savitzky-Golay smoothing (0 = none)
    train_in_worker: true            # train in a worker process at lower priority (false: in the node)
    train_timeout: 600.0             # s; a longer training is stopped and fails
    diagnostics_period: 1.0          # s

generator:
  ros__parameters:
    model_path: ~/gmmkvs_models/skill.json   # loaded at start-up if present
    model_topic: /learner/model      # latched announcements of new models
    joint_states_topic: /joint_states
    trajectory_topic: /joint_trajectory_controller/joint_trajectory   # with execution: topic
    execution: action                # action (FollowJointTrajectory: results, cancel) | topic
    action_name: /joint_trajectory_controller/follow_joint_trajectory
    server_timeout: 2.0              # s to wait for the action server (topic: a subscriber), then its answer
    goal_time_tolerance: 0.5         # s after the last point to get within goal_tolerance
    path_tolerance: 0.1              # rad, every joint; 0 = controller default, -1 = no check
    goal_tolerance: 0.01             # rad, every joint; 0 = controller default, -1 = no check
    wait_for_result: false           # true: ~/generate answers when the motion has ended
    robot_description_source: file   # file (urdf_path) | topic (the driver's latched /robot_description)
    urdf_path: ""                    # URDF file for source file; "" = the package's config/aubo_c5.urdf
    base_frame: aubo_base            # link plans and the preview are expressed in (the driver's base)
    tool_frame: wrist3_Link          # flange link the learned tool path is of
    joint_limits_path: ""            # "" = the package's config/joint_limits.yaml
    max_state_age: 0.5               # s; an older /joint_states is not planned from
    max_start_speed: 0.01            # rad/s; plans start only from an arm at rest
    dry_run: false                   # true: preview only, nothing sent to the controller
    velocity_scaling: 0.5            # fraction of the joint velocity limits, (0, 1]
    acceleration_scaling: 0.5        # fraction of the joint acceleration limits, (0, 1]
    waypoint_period: 0.01            # s between trajectory points
    stop_duration: 0.2               # s; time_from_start of the ~/stop hold point
    diagnostics_period: 1.0          # s
    # Workspace and self-collision gate (docs/safety.md), on every 200 Hz sample of the motion.
    # Switching a check off is logged as a warning and shown on /diagnostics.
    check_workspace: true            # keep-in box + table plane for every link origin and the tool
    check_self_collision: true       # URDF link capsules (config/aubo_c5.urdf) against each other
    workspace_box: []                # [x_min, y_min, z_min, x_max, y_max, z_max] m; [] = demonstrated + margin
    workspace_margin: 0.10           # m around the workspace demonstrated at training
    default_workspace_box: [-1.0, -1.0, -1.0, 1.0, 1.0, 1.25]   # m; skills trained before it was stored
    table_height: 0.0                # m, z of the table surface in the base frame (the mounting face)
    table_margin: 0.03               # m every link origin and the tool keep above the table
    self_collision_margin: 0.005     # m between link capsules
    collision_sample_rate: 200.0     # Hz; the controller's update rate
    collision_urdf: ""               # "" = the package's capsules (config/aubo_c5.urdf), by joint name
