# Nightly regression run: installs the project the README's way (make, from pyproject.toml and
# constraints.txt), runs `btbench nightly` against the committed references and keeps the
# sweep folders and verdicts. CI itself (.ci/run) stays the smoke tier.
name: nightly
on:
  schedule:
    - cron: "0 2 * * *"
  workflow_dispatch:
jobs:
  nightly:
    runs-on: ubuntu-latest
    timeout-minutes: 1440
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"
      - name: TeX for the paper's PDF (Debian packages, as .ci/run installs them)
        run: sudo apt-get update -qq && sudo apt-get install -y -qq --no-install-recommends $(cat .ci/tex-packages)
      - name: Run, report and compare
        # Learned suites join SUITES as their nightly references are committed (issue 22).
        run: make nightly
      - name: Keep the sweeps and verdicts
        if: always()
        uses: actions/upload-artifact@v4
        with:
          name: nightly-${{ github.run_id }}
          path: |
            results/runs/*/report.md
            results/runs/*/verdict.*
            results/runs/*/figures
            results/runs/**/manifest.json
            results/runs/**/*.parquet
      - name: The paper from the committed references, with its PDF
        if: always()
        run: make paper
      - name: Keep the paper
        if: always()
        uses: actions/upload-artifact@v4
        with:
          name: paper-${{ github.run_id }}
          path: paper/
