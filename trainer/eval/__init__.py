"""Evaluation: recall of proposals against ground truth (sonar-eval), the window-set ceiling
(sonar-oracle), pictures (sonar-visualize), and the baselines the CNN is compared with."""
