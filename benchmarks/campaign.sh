#!/usr/bin/env bash
# The GPU measurement campaign of issue #7, one stage per call of the device tool.
#
#   bash benchmarks/campaign.sh STAGE [OUT]      # OUT defaults to $OUT, else benchmarks/results
#
# Each stage is one measurement that fits a few minutes of an H100 (compiles included) and
# writes its JSON + Markdown under OUT as it goes (benchmarks/train.py after every epoch), so a
# machine taken back mid-call loses at most the stage in flight. Carry the wheels the GPU image
# lacks as `.whl/`, or ship them once in parts (see benchmarks/README.md); they are installed
# into /tmp/site here.
#
# Stages, in the order they are worth running:
#   reach        FetchReach, her, fast physics: time to 0.95 test success (target: 1 min)
#   reach-side   FetchReach, her, 3 seeds, the push stage's sizes (2 cycles an epoch), side by
#                side with 3 SB3 processes (SB3 reaches 1.0 in ~10 s of CPU training there)
#   push         FetchPush, her, 3 vmapped seeds, fast physics: time to 0.95 median (5 min),
#                side by side with 3 SB3 DDPG + HER processes on the same machine's CPU cores
#                (benchmarks/side_by_side.py; carry the SB3 / gymnasium wheels too)
#   envs-fetch   FetchPush throughput, fast physics, N = 1,536 (the push run's) / 16k, with
#                contacts="all" beside "touched" (the 9 geom pairs gymnasium-robotics' env
#                touches instead of 14: benchmarks/contacts.py)
#   envs-solver  FetchPush "fast" at N = 16k with fewer solver iterations, each with contacts
#                "all" and "touched": 10 / 4 Newton / line-search iterations beside the
#                preset's 10 / 10, then 6 / 4 (they pass the scripted-controller parity test
#                on a CPU: benchmarks/presets.py)
#   envs-hand    HandManipulateBlockRotateXYZ throughput, reference and fast, N = 4k / 16k
#   dpp          benchmarks/dpp.py (stages of the DTGSH selection, Jacobi eigh on GPU; the
#                complement path beside the 64-step direct one; 40 minibatches a call)
#   samplers     benchmarks/samplers.py (each with its 40-ahead cost, train.sample_ahead)
#   short        for a session's last ~400 s: samplers.py for her, dtgsh and dtgsh-lowrank (at
#                most 150 s), then HandManipulateBlockRotateXYZ "reference" at N = 16,384
#                (carry .whl)
#   parts        keeps the part carried in .wq/N (benchmarks/pack_wheels.py, split_wheel.sh)
#                in runs/wq and joins the file there once every part has come (one call per
#                part); a bundle of wheels is unpacked there, and later stages install from it
#                (no .whl carried); a pure-JAX stage (samplers, dpp) needs no wheels and can
#                follow it in the same call, so a first part's call measures something too
#   warp-physics FetchPush's physics of one env step, MJX JAX vs Warp, N = 1,536 / 16,384,
#                fast preset, with the agreement of each with C MuJoCo
#                (benchmarks/warp_physics.py; warp-lang from runs/wq, see parts)
#   envs-warp    FetchPush at N = 16,384 on MuJoCo Warp beside MJX's JAX code (--impl warp
#                jax: the env step and its raw physics, side by side, Warp first so that a call
#                cut short keeps it; warp-lang from runs/wq; merge the call's JSON into the
#                committed envs-<gpu>.json with benchmarks/envs.py --merge)
#   envs-hand-warp  the same for HandManipulateBlockRotateXYZ, "fast" preset, N = 16,384
#   push-warp    the push stage's FetchPush run (her, 3 seeds, 280 s, the same sizes) on MuJoCo
#                Warp (impl=warp, naconmax filled in by train.py), without SB3: time to 0.95
#                on physics whose env step ran 9.5x MJX's JAX code's at N = 16,384 (H100);
#                the run steps 3 x 512 worlds (warp-lang from runs/wq)
#   compile      FetchPush epoch program at the push stage's sizes (one seed), test episodes
#                in a separate vs a shared rollout (benchmarks/compile.py; two compiles)
#   determinism  FetchPickAndPlace on MuJoCo Warp, her, 3 seeds, 512 envs a seed, 2 cycles an
#                epoch: does one seed give the same env rollout and the same 2 epochs twice in a
#                process and across fresh processes, under XLA's default and its
#                deterministic-ops setting (benchmarks/determinism.py; warp-lang from runs/wq;
#                a replay of the 2 epochs' 102,400 transitions a seed, which every process
#                hashes after each epoch, instead of the runs' 19M)
#   determinism-point  the same for the learner alone: PointReach (pure JAX, no wheels, no
#                MJX), the GPU defaults of jaxher train, 3 seeds
#   pnp-her      FetchPickAndPlace, her, 3 seeds, the push stage's sizes (curve against
#   pnp-dtgsh    DTGSH's table); dtgsh the same, in its own call (two compiles of ~4 min
#                do not fit one call)
#   hand-her     HandManipulateBlockRotateXYZ, her / dtgsh, 3 seeds each, the same sizes
#   hand-dtgsh   (these four resume: call a stage again on the warm machine to extend its run;
#                BUDGET=SECONDS sets their training time per call, default 240; GYM_EVAL=N
#                scores the final policies in gymnasium-robotics' env, N episodes a seed;
#                BUDGET=0 GYM_EVAL=N scores the saved run without training or compiling)
#   pnp-her-warp, pnp-dtgsh-warp, hand-her-warp, hand-dtgsh-warp
#                the four resumable runs on MuJoCo Warp (impl=warp; warp-lang from runs/wq):
#                Hand epochs took 8.2 s (her) and 12.1 s (dtgsh) there against 22 s and 29 s
#                on MJX's JAX code (H200); the first epoch of a machine whose Warp kernel
#                cache is empty built the kernels for 83 s (train.py now times that apart)
#   pnp-both     pnp-her and pnp-dtgsh (hand-her and hand-dtgsh) at once, two processes on
#   hand-both    the one GPU, each with 45 % of its memory: one call's start, cache loads and
#                budget serve both curves. They do not fill each other's idle time: Hand
#                epochs took 57 s (her) and 64 s (dtgsh) together on an H100 (2026-12-16),
#                22 s and 29 s alone on an H200 (1.2x the H100's speed at a DDPG step): about
#                one after the other. Their JSONs name the run beside them; compare such
#                curves per env step, and per second only with runs that had the same
#                company. Six files come back: each run's JSON and Markdown (no plots: a call returns 8 files at
#                most; draw them with train.py --plot-only and curves.py) and
#                OUT/log-<task>-<sampler>.txt; the two curves' table is printed.
#
# DRY_RUN=1 prints each stage's commands instead of running them (no install, no GPU).
set -euo pipefail
stage=${1:?usage: campaign.sh STAGE [OUT]}
out=${2:-${OUT:-benchmarks/results}}
self="$(cd "$(dirname "$0")" && pwd)/$(basename "$0")"
stages="reach reach-side push envs-fetch envs-solver envs-hand dpp samplers compile pnp-her pnp-dtgsh hand-her
  hand-dtgsh pnp-both hand-both parts warp-physics envs-warp envs-hand-warp push-warp pnp-her-warp
  pnp-dtgsh-warp hand-her-warp hand-dtgsh-warp short determinism
  determinism-point"
stages=$(echo $stages)
if [[ " $stages " != *" $stage "* ]]; then  # before any install or compile
  echo "unknown stage '$stage'; stages: $stages" >&2
  exit 2
fi
# Training seconds per call of the resumable stages: shorter calls lose less when a machine
# is taken back mid-call (nothing comes back then), at one more compile-cache load each.
# BUDGET=0 with GYM_EVAL=N trains nothing and scores the saved run (no epoch compiled).
budget=${BUDGET:-240}
if ! [[ $budget =~ ^(0|[1-9][0-9]*)$ ]]; then
  echo "BUDGET must be a whole number of seconds >= 0, got '$budget'" >&2
  exit 2
fi
# Episodes a seed of the final policies in gymnasium-robotics' own env, under its physics and
# the port's "fast" preset (the resumable stages; 0: none). A task-level check of the preset,
# on the host's CPU after the call's training (Hand: ~0.2 s an episode).
gym_eval=${GYM_EVAL:-0}
if ! [[ $gym_eval =~ ^[0-9]+$ ]]; then
  echo "GYM_EVAL must be a whole number of episodes >= 0, got '$gym_eval'" >&2
  exit 2
fi
if [ "$budget" = 0 ] && [ "$gym_eval" = 0 ]; then
  echo "BUDGET=0 trains nothing; with GYM_EVAL=0 the call would do nothing: give GYM_EVAL=N" >&2
  exit 2
fi
cd "$(dirname "$0")/.."
if [ "$stage" = parts ]; then  # no install: this call only carries a part
  if [ -n "${DRY_RUN:-}" ]; then
    echo "keep .wq/*/part-* in runs/wq; join them into the wheel of .wq/*/MANIFEST once all came"
    exit 0
  fi
  mkdir -p runs/wq
  manifests=(.wq/*/MANIFEST)
  if [ ! -f "${manifests[0]}" ]; then
    echo "parts: no .wq/N/MANIFEST in the tree; carry one of the folders benchmarks/split_wheel.sh wrote" >&2
    exit 2
  fi
  if [ -f runs/wq/MANIFEST ] && ! cmp -s runs/wq/MANIFEST "${manifests[0]}"; then
    rm -f runs/wq/part-* runs/wq/MANIFEST  # parts of another wheel
  fi
  for m in "${manifests[@]}"; do cp "$(dirname "$m")"/part-* runs/wq/; cp "$m" runs/wq/MANIFEST; done
  read -r name sum count < runs/wq/MANIFEST
  have=$(find runs/wq -name 'part-*' | wc -l)
  if [ "$have" -lt "$count" ]; then
    echo "parts: $have of $count parts of $name in runs/wq"
    exit 0
  fi
  cat runs/wq/part-* > "runs/wq/$name"
  if ! echo "$sum  runs/wq/$name" | sha256sum -c --quiet -; then
    rm -f "runs/wq/$name"
    echo "parts: $name joined from runs/wq/part-* has the wrong SHA-256; split and carry again" >&2
    exit 1
  fi
  rm -f runs/wq/part-*
  echo "parts: runs/wq/$name joined from $count parts, SHA-256 checked"
  if [[ $name == *.tar ]]; then  # wheels bundled by benchmarks/pack_wheels.py
    tar -xf "runs/wq/$name" -C runs/wq
    echo "parts: unpacked into runs/wq:" $(tar -tf "runs/wq/$name")
    rm -f "runs/wq/$name"
  fi
  exit 0
fi
run() {
  if [ -n "${DRY_RUN:-}" ]; then
    printf '%q ' ${XLA_PYTHON_CLIENT_MEM_FRACTION:+XLA_PYTHON_CLIENT_MEM_FRACTION=$XLA_PYTHON_CLIENT_MEM_FRACTION} "$@"
    echo
  else
    "$@"
  fi
}
install() {  # install TARGET WHEEL...: the wheels into TARGET, first on PYTHONPATH
  local target=$1
  shift
  python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade \
    --target "$target" "$@"
  export PYTHONPATH=$target${PYTHONPATH:+:$PYTHONPATH}
}
if [ -z "${DRY_RUN:-}" ] && ! python3 -c "import mujoco.mjx" 2>/dev/null; then
  if [ -d .whl ]; then
    install /tmp/site .whl/*.whl
  elif compgen -G "runs/wq/mujoco_mjx-*.whl" >/dev/null; then  # shipped by parts, no carry
    install /tmp/site runs/wq/*.whl
  fi
fi
if [[ $stage == *warp* || $stage == determinism ]] && [ -z "${DRY_RUN:-}" ] \
  && ! python3 -c "import warp" 2>/dev/null; then
  shipped=(runs/wq/*.whl)
  if [ ! -f "${shipped[0]}" ]; then
    echo "$stage: warp-lang is not installed and runs/wq holds no wheel; ship it with" \
      "benchmarks/split_wheel.sh and the parts stage first" >&2
    exit 2
  fi
  install /tmp/site-warp "${shipped[@]}"
fi
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH} PYTHONUNBUFFERED=1
train_args="--no-pieces --target 0.95"
train="python3 benchmarks/train.py --out $out $train_args"
envs="python3 benchmarks/envs.py --out $out --append --budget 1.0"
# 512 envs a seed: the env step's latency, not the batch, bounds the reference's 38 (each
# cycle is 50 sequential steps), so a cycle takes 13x the reference's episodes and
# 539 = 40 x 512 / 38 gradient steps of its batch: the same replay ratio, with the targets
# updated every 40 steps as in the reference's cycle (without it, 2026-12-14: no learning in
# 1.2M FetchPush env steps a seed, the targets moving once per 539 steps).
n512="--set train.num_envs=512 --set train.cycles_per_epoch=4 --set train.grad_steps_per_cycle=539
  --set train.target_update_every=40"
big="--tag n512 $n512"
long="--resume runs/campaign/$stage --compile-cache runs/xla --gymnasium-eval $gym_eval"
case $stage in
  reach) run $train --env FetchReach --env-option physics=fast --epochs 5 ;;
  reach-side) run python3 benchmarks/side_by_side.py --out "$out" --sb3-out "$out/sb3" \
          --sb3-env FetchReach-v4 --sb3-seeds 3 --sb3-threads 4 --sb3-budget 60 \
          --sb3-eval-every 5 --sb3-eval-episodes 20 -- \
          $train_args --env FetchReach --env-option physics=fast --seeds 3 \
          --epochs 40 --time-budget 60 $big --set train.cycles_per_epoch=2 ;;
  # The call limit is 600 s: wheels ~15 s + compile ~250 s + 280 s (+ the epoch in flight).
  push) run python3 benchmarks/side_by_side.py --out "$out" --sb3-out "$out/sb3" --sb3-env FetchPush-v4 \
          --sb3-seeds 3 --sb3-threads 4 --sb3-budget 300 -- \
          $train_args --env FetchPush --env-option physics=fast --seeds 3 \
          --epochs 60 --time-budget 280 $big ;;
  push-warp) run $train --env FetchPush --env-option physics=fast --env-option impl=warp \
          --seeds 3 --epochs 60 --time-budget 280 --tag n512-warp $n512 ;;
  envs-fetch) run $envs --tasks FetchPush --physics fast --sizes 1536 16384 --contacts all touched ;;
  envs-solver) run $envs --tasks FetchPush --physics fast --sizes 16384 --ls-iterations 10 4 \
         --contacts all touched
       run $envs --tasks FetchPush --physics fast --sizes 16384 --iterations 6 \
         --ls-iterations 4 --contacts all touched ;;
  envs-warp) run $envs --tasks FetchPush --physics fast --sizes 16384 --impl warp jax ;;
  envs-hand-warp) run $envs --tasks HandManipulateBlockRotateXYZ --physics fast --sizes 16384 \
         --impl warp jax ;;
  envs-hand) run $envs --tasks HandManipulateBlockRotateXYZ --physics reference fast --sizes 4096 16384 ;;
  dpp) run python3 benchmarks/dpp.py --out "$out" ;;
  warp-physics) run python3 benchmarks/warp_physics.py --out "$out" --tasks FetchPush --physics fast \
         --sizes 1536 16384 --warp-box-box primitive ccd ;;
  samplers) run python3 benchmarks/samplers.py --out "$out" ;;
  # For a session's last ~400 s of device time: the samplers last added (pure JAX; files
  # written after each, so the timeout keeps what finished), then the Hand env's one row not
  # yet measured (reference physics at N = 16,384; "fast" there is 70,464 steps/s, H200).
  short) run timeout 150 python3 benchmarks/samplers.py --out "$out" --samplers her,dtgsh,dtgsh-lowrank \
           || echo "short: samplers.py stopped at 150 s; its files hold the samplers that finished"
         run $envs --tasks HandManipulateBlockRotateXYZ --physics reference --sizes 16384 ;;
  determinism) run python3 benchmarks/determinism.py --out "$out" --env FetchPickAndPlace \
         --env-option physics=fast --env-option impl=warp --tag n512-c2 $n512 \
         --set train.cycles_per_epoch=2 --set replay.capacity=102400 --seeds 3 --epochs 2 \
         --settings default deterministic-ops ;;
  determinism-point) run python3 benchmarks/determinism.py --out "$out" --env PointReach \
         --seeds 3 --epochs 2 --settings default deterministic-ops ;;
  compile) run python3 benchmarks/compile.py --out "$out" --env FetchPush --env-option physics=fast \
         $big ;;
  # Repeated calls on one warm machine continue the run (runs/ is git-ignored, so it stays
  # there between calls); a fresh machine starts it again (see "invocations" in the JSON).
  pnp-her|pnp-dtgsh|hand-her|hand-dtgsh|pnp-her-warp|pnp-dtgsh-warp|hand-her-warp|hand-dtgsh-warp)
    run_of=${stage%-warp}  # pnp-her-warp: pnp-her's run on MuJoCo Warp
    task=$([ "${run_of%%-*}" = pnp ] && echo FetchPickAndPlace || echo HandManipulateBlockRotateXYZ)
    sizes=$([ "$run_of" = "$stage" ] && echo "$big" \
      || echo "--env-option impl=warp --tag n512-warp $n512")
    run $train --env "$task" --env-option physics=fast $sizes --seeds 3 \
         --sampler "${run_of#*-}" --epochs 60 --time-budget "$budget" $long \
         ${BESIDE:+--beside "$BESIDE"} ${NO_PLOT:+--no-plot} ;;
  pnp-both|hand-both)
    task=${stage%-both} pids=() rc=0
    child() {  # child STAGE OTHER: one of the two runs, 45 % of the GPU's memory each
      XLA_PYTHON_CLIENT_MEM_FRACTION=0.45 BESIDE="$task-$2 (campaign.sh $stage)" NO_PLOT=1 \
        bash "$self" "$task-$1" "$out"
    }
    for s in her dtgsh; do  # PYTHONPATH is exported, so the children skip the install
      other=$([ "$s" = her ] && echo dtgsh || echo her)
      log=$out/log-$task-$s.txt
      if [ -n "${DRY_RUN:-}" ]; then  # each child's commands, in turn; no logs written
        echo "== $task-$s (in the background, log: $log)"
        child "$s" "$other"
      else
        child "$s" "$other" >"$log" 2>&1 &
        pids+=($!)
      fi
    done
    for pid in "${pids[@]}"; do wait "$pid" || rc=$?; done
    if [ -z "${DRY_RUN:-}" ]; then
      for s in her dtgsh; do
        echo "== $task-$s"
        tail -n 25 "$out/log-$task-$s.txt"
      done
    fi
    env=$([ "$task" = pnp ] && echo fetchpickandplace || echo handmanipulateblockrotatexyz)
    # The table only: a call returns 8 files at most, and the plots (train.py --plot-only,
    # curves.py) are drawn from the JSONs afterwards.
    run python3 benchmarks/curves.py "$out"/train-$env-*-n512-*.json --out runs/curves | tail -n 12
    exit $rc ;;
esac
