"""The inference side, free of ROS: keyframes, chunker, loop detection, the streaming pipeline
that turns frames into chunk predictions with a backend, and its resume point."""
