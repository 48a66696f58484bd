"""Model inference: the paper's CNN (Appendix A), label scaling, the weights file, the predictors."""
