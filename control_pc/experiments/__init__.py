"""The paper's three experiments: procedures, metrics, recording, plots and ``farm run``."""
