# Tolerance of one joint for FollowJointTrajectory (path or goal).
# 0 = the controller's default; a negative value = no check.
string name
float64 position      # rad (or m for a prismatic joint)
float64 velocity      # rad/s
float64 acceleration  # rad/s^2
