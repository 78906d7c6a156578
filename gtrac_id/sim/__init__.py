"""Bus logs from the model: simulated scenarios, replays, synthetic traffic, the sample suite."""
