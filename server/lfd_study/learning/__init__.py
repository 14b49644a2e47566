"""Learning from demonstration: datasets, the paper's CNN, training, evaluation, learners."""
