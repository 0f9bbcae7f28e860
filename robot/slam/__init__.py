"""Graph SLAM for the 2-D laser: log readers, scan matching, pose graph, map output."""
