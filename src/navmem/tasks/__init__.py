"""Tasks: the benchmarks as episode samplers (move-to goals, point goal, objectnav, lifelong) and the navigation metrics."""
