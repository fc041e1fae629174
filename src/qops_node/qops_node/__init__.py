"""QOPS: batched iLQG planner and feedback controller for the arm, and the demonstrations."""
