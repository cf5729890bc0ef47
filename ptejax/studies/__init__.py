"""Studies built on the closed loop: speed-up comparisons, four blocks, videos, grasp traces."""
