"""Application pipelines shared by the CLI and the nodes (training, plots); ROS-free."""
