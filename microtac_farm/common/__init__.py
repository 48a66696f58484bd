"""What every package shares: typed errors, the cycle timer, run folders, the lab's recording layout."""
