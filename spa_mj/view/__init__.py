"""The drive drawn: the MJCF model's visual parts posed from a recorded run, its still and videos."""
