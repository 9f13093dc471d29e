#!/bin/bash
# The shipped model's envelope (issue 48 item 5) as a queue: every sweep raw and through the
# safety filter, 20 episodes a point, resumable (--resume keeps the finished points; run the
# script again to go on). Not yet run: about 5-7 h on 2 cores in all, alone on the machine.
#   bash experiments/envelope.sh
# Results: docs/envelope/<sweep>-<raw|filter>/ (sweep-*.md, .json, .png); the table and the
# regions where robot success stays >= 0.95 go to docs/shipped-policy.md.
set -u
HERE=$(cd "$(dirname "$0")/.." && pwd)
PY=${PY:-$HERE/.venv/bin/rvop-dist}
OUT=$HERE/docs/envelope
sweep() {  # name, then eval arguments
  local name=$1; shift
  for mode in raw filter; do
    local extra=()
    [ "$mode" = filter ] && extra=(--safety-filter)
    echo "$(date +%T) $name-$mode"
    "$PY" eval --checkpoint "$HERE/models/rvop-sac-cpu" --episodes 20 --workers 2 --no-progress \
        --out "$OUT/$name-$mode" --resume "${extra[@]}" "$@" || echo "$name-$mode: exit $?"
  done
}
# robot count 2-40 on circles (radius 6 m: 40 robots 0.94 m apart on the circle) and random scenes
sweep robots-circle --scenes "circle:N=20,r=6" --sweep robots=2,5,10,20,30,40
sweep robots-random --scenes "random:N=10,size=10" --sweep robots=2,5,10,20,30,40
# the robot itself: radius (m), top speed (m/s), a payload (kg) on the training scenes' crossings
sweep radius --scenes 2-4,5-4 --sweep env.robot.radius=0.1,0.15,0.2,0.25,0.3
sweep max-speed --scenes 2-4,5-4 --sweep env.robot.max_speed=0.5,0.75,1.0,1.25
sweep added-mass --scenes 2-4,5-4 --sweep added_mass=0,50,100,300
# sensing noise: every robot's position and velocity as the policy knows them (the safety filter
# and the physics keep the true ones), std in m and m/s
sweep position-noise --scenes 2-4,5-4,6-2 --sweep env.obs.position_noise=0,0.02,0.05,0.1
sweep velocity-noise --scenes 2-4,5-4,6-2 --sweep env.obs.velocity_noise=0,0.05,0.1,0.2
