"""Physics (magnetics, robots, locomotion, contact, arm) and the control stages: policy -> arbiter -> actuation."""
