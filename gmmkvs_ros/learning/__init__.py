"""Learning: k-value selection, GMM fitting, GMR and the stabilised rollout; ROS-free."""
