"""ROS 2 MCAP run logs of LineTracking runs: writing, robust reading, lap segmentation."""
