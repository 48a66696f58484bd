"""Learning the pose/force model: datasets, training, the paper's four strategies, evaluation."""
