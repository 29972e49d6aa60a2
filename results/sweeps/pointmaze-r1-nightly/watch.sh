#!/bin/bash
# Back up the live pointmaze report run group by group (run from the main checkout, beside the
# two `btbench run` processes; see README.md): every 2 min, each seed group that finished and
# is not yet in README.md gets its row there, the sweep is copied here with copy_sweep.py
# --single-final-probes, the layout's door values are written to doors-LAYOUT.txt, and this
# folder is committed. The door values come from the live folder's raw probes, which a new
# machine's restored folder lacks: a session there sets DOORS_SUFFIX (e.g. -machine3) so that
# it writes doors-LAYOUT-machine3.txt (its own runs' values) and keeps the earlier machine's file.
#   DOORS_SUFFIX=-machine3 setsid nohup results/sweeps/pointmaze-r1-nightly/watch.sh > /dev/null 2>&1 < /dev/null &
set -u
cd "$(dirname "$0")/../../.."
live=${LIVE:-/work/runs/pointmaze-r1-nightly}
here=results/sweeps/pointmaze-r1-nightly
log=${LOG:-/work/runs/pm_watch.log}
while true; do
  rows=$(.venv/bin/python $here/group_rows.py "$live" $here/README.md 2>>"$log")
  if [ -n "$rows" ]; then
    .venv/bin/python results/copy_sweep.py --single-final-probes "$live" $here >> "$log" 2>&1
    echo "$rows" >> $here/README.md
    # The door values of each layout just backed up (from the live raw probes, not kept).
    for layout in $(echo "$rows" | awk -F' [|] ' '{sub(/^[|] /, "", $1); print $1}' | sort -u); do
      (cd results/calibration && {
        echo "# python results/calibration/pointmaze_door_values.py $live $layout --episodes"
        echo "# $(date -u '+%F %H:%M') UTC, main at $(git rev-parse --short HEAD); $layout's finished groups"
        ../../.venv/bin/python pointmaze_door_values.py "$live" "$layout" --episodes 2>&1
      }) > $here/doors-$layout${DOORS_SUFFIX:-}.txt
    done
    what=$(echo "$rows" | awk -F' [|] ' '{sub(/^[|] /, "", $1); printf "%s%s %s %s", (NR > 1 ? "; " : ""), $1, $2, $3}')
    for _ in 1 2 3 4 5; do
      git add $here && git commit -qm "pointmaze sweep (revision 1): backed up $what" -- $here >> "$log" 2>&1 && break
      sleep 20
    done
    echo "$(date -u +%H:%M) backed up: $rows" >> "$log"
  fi
  sleep 120
done
