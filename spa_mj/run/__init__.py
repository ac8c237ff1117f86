"""One scenario, one run: assembly, the step check and refinement, metrics, the results
folder and its figures, and the pipeline that every command goes through."""
