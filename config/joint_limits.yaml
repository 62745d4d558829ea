# AUBO-C5 joint limits used by gmmkvs_ros.robot.timing (MoveIt joint_limits.yaml layout).
#
# Position limits come from config/aubo_c5.urdf (the driver's +-3.05 rad). Velocity limits
# come from the URDF too (the stricter of the driver's and aubo_description's figures); a
# max_velocity given here is only used when it is stricter still.
# AUBO publishes NO acceleration limits (its MoveIt config runs at acceleration scaling
# 0.1), so max_acceleration below is a conservative choice of this package: about 0.8 s
# to reach full speed on the big joints. Raise it only after checking on the real arm.
joint_limits:
  shoulder_joint:
    has_velocity_limits: true
    max_velocity: 2.566
    has_acceleration_limits: true
    max_acceleration: 3.0
  upperArm_joint:
    has_velocity_limits: true
    max_velocity: 2.566
    has_acceleration_limits: true
    max_acceleration: 3.0
  foreArm_joint:
    has_velocity_limits: true
    max_velocity: 2.566
    has_acceleration_limits: true
    max_acceleration: 3.0
  wrist1_joint:
    has_velocity_limits: true
    max_velocity: 3.107
    has_acceleration_limits: true
    max_acceleration: 4.0
  wrist2_joint:
    has_velocity_limits: true
    max_velocity: 3.107
    has_acceleration_limits: true
    max_acceleration: 4.0
  wrist3_joint:
    has_velocity_limits: true
    max_velocity: 3.107
    has_acceleration_limits: true
    max_acceleration: 4.0

# Fractions of the limits above used when the caller gives none, in (0, 1].
default_velocity_scaling_factor: 0.3
default_acceleration_scaling_factor: 0.3

# Waypoints must keep this distance (rad) from every position limit.
position_margin: 0.02
# The first trajectory point must be within this distance (rad, per joint) of the
# measured joint state, otherwise plan an explicit approach segment.
start_tolerance: 0.01
# Period (s) of the resampled trajectory points sent to the controller.
waypoint_period: 0.01
