#!/bin/bash
# When all 240 runs of the live pointmaze sweep are finished: give it the built-in suite's
# sweep.json (its task and configuration order, the same cells and contrasts; `source` names the
# reordered file the runs came from), copy it into results/reference/pointmaze-nightly (NOTES.md
# kept if there is one) and report it. Run from the main checkout:
#   results/sweeps/pointmaze-r1-nightly/finish.sh [LIVE]
set -eu
cd "$(dirname "$0")/../../.."
live=${1:-/work/runs/pointmaze-r1-nightly}
ref=results/reference/pointmaze-nightly
.venv/bin/python - "$live" <<'EOF'
import json
import sys
from pathlib import Path

from btbench.runner import _write_sweep
from btbench.storage import complete_runs
from btbench.suite import load

live = Path(sys.argv[1])
suite = load("pointmaze")
cells = suite.cells("nightly")
done = {run.relative_to(live).as_posix() for run in complete_runs(live)}
missing = [c.path.as_posix() for c in cells if c.path.as_posix() not in done]
if missing:
    sys.exit(f"{len(missing)} of {len(cells)} cells not finished, e.g. {missing[0]}")
old = json.loads((live / "sweep.json").read_text())
assert sorted(old["contrasts"]) == sorted(list(p) for p in suite.contrasts), "other contrasts"
_write_sweep(live, suite, "nightly", cells)
info = json.loads((live / "sweep.json").read_text())
info["source"] = f"{suite.source} (run from {old['source']}: the same cells, rooms and Single first)"
(live / "sweep.json").write_text(json.dumps(info, indent=2))
print(f"{len(cells)} cells finished; sweep.json is the built-in suite's")
EOF
notes=$(mktemp)
[ -f $ref/NOTES.md ] && cp $ref/NOTES.md "$notes"
rm -rf /tmp/pmref && .venv/bin/python results/copy_sweep.py --single-final-probes "$live" /tmp/pmref | tail -1
rm -rf /tmp/pmref/figures /tmp/pmref/report.md /tmp/pmref/report.csv
rm -rf $ref && cp -r /tmp/pmref $ref
[ -s "$notes" ] && cp "$notes" $ref/NOTES.md
.venv/bin/btbench report $ref | tail -3
du -sh $ref
