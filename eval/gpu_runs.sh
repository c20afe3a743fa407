#!/usr/bin/env bash
# GPU work of issue 40 in stages, each one device call of at most 9 minutes that resumes where the
# last one stopped (on the same warm machine: its outputs sit in the git-ignored runs/gpu/).
#
#   bash eval/gpu_runs.sh reproduce   # stage 1: `mjcomm reproduce` (everything), SIGTERM at 510 s, then --resume
#   bash eval/gpu_runs.sh bench       # stage 2: `mjcomm bench` at the paper's shape (PAIRS=10,
#                                     # LINALG=fused_batch_last; PAIRS=210: the reproduction's grid)
#   bash eval/gpu_runs.sh rules       # the energy issue's GPU confirmation: the rules study at
#                                     # --scale gpu, N = 2, 5, 10, 10 pairs per population
#                                     # (ARM=arm4_notwist, VIEW=positions, PAIRS=..., NS="5 10",
#                                     # METHODS="...", LAMBDAS="0.1 1", SETS="k=v ..."
#                                     # with TAG=name for its folder), then eval/shared_codes.py
#                                     # and eval/mirror_cp.py on its runs
#   bash eval/gpu_runs.sh pool        # stages 3-4: the zs-v2 pool at SCALE (default 0.02: 509 s on
#                                     # one H200; not resumable: one call must fit it), then
#   bash eval/gpu_runs.sh baselines   # every built-in method on zs-v2 against it (resumes;
#                                     # POOL=DIR for another pool, SCALE its scale, FROM=DIR
#                                     # a committed cut-off table to go on from)
#
# Run on the GPU machine after `source .whl/setup.sh` (see docs/performance.md), with
# MJCOMM_COMMIT=<the commit run> in front where that machine's copy of the repository carries
# stale git metadata (a synced working tree): every provenance record and calls.jsonl then name
# it instead of the stale HEAD (`mjcomm.core.checkpoint.git_commit`). What a stage
# made is packed into $OUT (when set) so that it comes back: small files in one tarball, the
# populations in tarballs of at most 15 MiB.
set -uo pipefail
stage=${1:?usage: bash eval/gpu_runs.sh reproduce|bench|rules|pool|baselines}
limit=${LIMIT_S:-510}
root=runs/gpu
mkdir -p "$root"
log="$root/calls.jsonl"
t0=$(date +%s)
gpu=$(nvidia-smi --query-gpu=name --format=csv,noheader 2>/dev/null | head -1)
commit=${MJCOMM_COMMIT:-$(git rev-parse --short HEAD 2>/dev/null || echo unknown)}
case "$stage" in
  reproduce)
    out="$root/reproduce"
    args=(--out "$out" --quiet)
    [ -f "$out/reproduce.log.jsonl" ] && args+=(--resume)
    timeout -s TERM -k 60 "$limit" python -m mjcomm reproduce "${args[@]}" 2>&1 | tee -a "$root/reproduce_console.txt"
    rc=${PIPESTATUS[0]}
    ;;
  bench)
    out="$root/bench"
    mkdir -p "$out"
    pairs=${PAIRS:-10}; linalg=${LINALG:-fused_batch_last}
    bargs=(--pairs "$pairs" --batch 1024 --linalg "$linalg" --out "$out/bench_p${pairs}_${linalg}.json")
    [ "$pairs" -gt 10 ] && bargs+=(--skip-sequential)  # P single-pair steps would take minutes
    timeout -s TERM -k 30 "$limit" python -m mjcomm bench "${bargs[@]}" 2>&1 | tee -a "$root/bench_console.txt"
    rc=${PIPESTATUS[0]}
    ;;
  rules)
    arm=${ARM:-arm4}; view=${VIEW:-positions_rotations}
    out="$root/rules_${arm}_${view}${TAG:+_$TAG}"
    # 10 pairs per population: at the CPU scale one pair in 6 took the others' mirror image
    # shellcheck disable=SC2206  # NS, METHODS and LAMBDAS are word lists
    args=(--study rules --scale gpu --n-intents ${NS:-2 5 10} --out "$out" --set "arm=$arm" --set "view=$view"
          --set "population_size=${PAIRS:-10}")
    [ -n "${METHODS:-}" ] && args+=(--methods $METHODS)  # default: the study's two
    [ -n "${LAMBDAS:-}" ] && args+=(--lambdas $LAMBDAS)  # default: 0.01 0.1 1 10
    for kv in ${SETS:-}; do args+=(--set "$kv"); done  # e.g. SETS="other_play=mirror" TAG=otherplay
    [ -d "$out" ] && args+=(--resume)
    timeout -s TERM -k 30 "$limit" python eval/grounding.py "${args[@]}" 2>&1 | tee -a "$root/rules_console.txt"
    rc=${PIPESTATUS[0]}
    runs=$(ls -d "$out"/runs/*/ 2>/dev/null | wc -l)
    evals=$(ls "$out"/runs/*/eval.json 2>/dev/null | wc -l)
    # once every run is evaluated (even if the table step failed): which pairs share a code,
    # and whether the blocks are mirror images
    if [ "$runs" -gt 0 ] && [ "$evals" -eq "$runs" ]; then
      python eval/shared_codes.py "$out"/runs/* --out "$out/shared_codes.json" | tee -a "$root/rules_console.txt"
      left=$((limit - $(date +%s) + t0))
      if [ "$left" -gt 60 ]; then
        # the lambdas at which the pairs speak (the rules study's grid is 0.01, 0.1, 1, 10)
        speak=$(ls -d "$out"/runs/*_lam0.01 "$out"/runs/*_lam0.1 2>/dev/null)
        # shellcheck disable=SC2086  # one run directory per word
        [ -n "$speak" ] && timeout -s TERM -k 30 "$left" python eval/mirror_cp.py $speak \
          --out "$out/mirror_cp.json" 2>&1 | tee -a "$root/rules_console.txt"
      else
        echo "mirror_cp: $left s left of $limit: run this stage again (the study resumes as done)" | tee -a "$root/rules_console.txt"
      fi
    fi
    ;;
  pool)
    scale=${SCALE:-0.02}
    out="$root/pool-zs-v2"
    [ -f "$out/manifest.json" ] || rm -rf "$out"
    timeout -s TERM -k 30 "$limit" python train/build_pool.py --suite zs-v2 --scale "$scale" --out "$out" 2>&1 | tee -a "$root/pool_console.txt"
    rc=${PIPESTATUS[0]}
    ;;
  baselines)
    scale=${SCALE:-0.02}
    out="$root/baselines-zs-v2"
    pool=${POOL:-$root/pool-zs-v2}  # or a committed one: eval/results/gpu_stages_h200_61ddc58/pool-zs-v2 (scale 0.02)
    # FROM=DIR: a committed cut-off table (e.g. eval/results/gpu_stages_h100_12f21f0/baselines-zs-v2_cutoff)
    # seeds a fresh machine's folder, so --resume skips what that run finished
    if [ -n "${FROM:-}" ] && [ ! -d "$out" ]; then cp -r "$FROM" "$out"; fi
    timeout -s TERM -k 30 "$limit" python eval/benchmark_baselines.py --suite zs-v2 --scale "$scale" --pool "$pool" --out "$out" --resume 2>&1 | tee -a "$root/baselines_console.txt"
    rc=${PIPESTATUS[0]}
    ;;
  *) echo "unknown stage '$stage': use reproduce, bench, rules, pool or baselines" >&2; exit 2 ;;
esac
t1=$(date +%s)
printf '{"stage": "%s", "rc": %d, "wall_s": %d, "gpu": "%s", "commit": "%s", "ended": "%s"}\n' \
  "$stage" "$rc" "$((t1 - t0))" "$gpu" "$commit" "$(date -u +%FT%TZ)" >> "$log"
if [ -n "${OUT:-}" ]; then
  tar czf "$OUT/small.tar.gz" --exclude='population*' --exclude='grids' --exclude='*.npz' "$root" 2>/dev/null
  if [ -f "$root/pool-zs-v2/manifest.json" ]; then
    tar czf "$OUT/pool-zs-v2.tar.gz" -C "$root" pool-zs-v2  # its .npz files too (about 2-5 MB)
  fi
  if ls "$root"/*/runs/*/population* >/dev/null 2>&1; then  # reproduce's and the rules studies'
    tar cf - "$root"/*/runs/*/population* | split -b 15M - "$OUT/populations.tar.part-"
  fi
fi
exit "$rc"
