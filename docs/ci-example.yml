# A GitHub-style workflow that gates a controller on its validation cases (docs/validation.md).
# Copy it to .github/workflows/validate.yml in your fork of this repository (a controller added
# as in docs/extending.md, its claims in experiments/validation/validate_*.toml). Any runner with
# Python >= 3.11 works the same way: install, run pytest --spa-mj, keep the results on failure.
name: validate

on: [push, pull_request]

jobs:
  validate:
    runs-on: ubuntu-latest
    env:
      MPLBACKEND: Agg          # headless figures
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"

      - name: install
        run: python -m pip install -e ".[test]"

      # One test per case and engine; a failure names the metric, the limit, the measured
      # value, the margin, the run's results folder and its status line.
      - name: validation cases
        run: >
          python -m pytest --spa-mj experiments/validation -q
          --spa-mj-out validation-results --junitxml validation.xml

      # Or the same cases without pytest, with a table on the job's summary page:
      #   run: spa-mj check experiments/validation --out validation-results --junit validation.xml
      #        --markdown "$GITHUB_STEP_SUMMARY"

      - name: upload the results folders
        if: failure()
        uses: actions/upload-artifact@v4
        with:
          name: validation-results
          path: |
            validation-results/
            validation.xml
