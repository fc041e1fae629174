"""The simulated two-joint, six-muscle arm of Marin et al. (2011) and its batched episode runner."""
