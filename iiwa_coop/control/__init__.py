"""The paper's controller and its baselines: the observer (7), the formation feedback
(9)-(10), the bounds (12c), the QP (12) and the recurrent network (16) that solves it."""
