"""The paper's simulation section reproduced: runs, claims and the report."""
