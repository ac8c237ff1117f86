"""Many runs: sweeps and their design, executors, statistics, study figures, margins and tuning."""
