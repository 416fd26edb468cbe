#!/bin/bash
# One femxdem scene on a Slurm cluster, MPI backend (docs/cluster.md explains every line).
#   sbatch docs/cluster/femxdem.slurm                         # the paper's cube CTC
#   SCENE=studies/scenes/paper/weak_cube_pbc.toml sbatch docs/cluster/femxdem.slurm
# A job that reaches its time limit is killed; the next job of the chain (queued below)
# continues the run from its last checkpoint with --resume, until summary.json says done.
# tests/test_cluster_recipe.py runs this file (and its mpirun line) with 3 local ranks.
#SBATCH --job-name=femxdem
#SBATCH --nodes=2
#SBATCH --ntasks-per-node=40
#SBATCH --cpus-per-task=1
#SBATCH --mem-per-cpu=2G
#SBATCH --time=12:00:00
#SBATCH --output=%x-%j.out
set -euo pipefail

# where things live: on a file system that every node mounts (ranks read the packings and
# write their RVE checkpoint states themselves)
WORK=${WORK:-$HOME/femxdem}
SCENE=${SCENE:-$WORK/studies/scenes/paper/cube_ctc.toml}
RUN=${RUN:-$WORK/runs/paper/$(basename "$SCENE" .toml)}
export FEMXDEM_CACHE=${FEMXDEM_CACHE:-$WORK/cache}   # packings: $FEMXDEM_CACHE/packings
export OMP_NUM_THREADS=1                             # YADE single-threaded: one core per rank
export PATH=$WORK/.venv/bin:$PATH                    # femxdem, and YADE's Python
RANKS=${RANKS:-${SLURM_NTASKS:-3}}                   # rank 0 the FEM, RANKS-1 ranks the RVEs
MPI_OPTIONS=${MPI_OPTIONS:---bind-to core --map-by core}

done_already() {
    [ -f "$RUN/summary.json" ] && python3 -c 'import json, sys
sys.exit(0 if json.load(open(sys.argv[1])).get("completed") else 1)' "$RUN/summary.json"
}
if done_already; then
    echo "$RUN: completed"; exit 0
fi
# the next link of the chain, queued before this one starts working (it waits for this
# job's end); cancelled below when femxdem ends by itself (done, or failed: not a time limit)
NEXT=
if [ -n "${SLURM_JOB_ID:-}" ]; then
    NEXT=$(sbatch --parsable --dependency=afterany:"$SLURM_JOB_ID" --export=ALL "$0")
fi

# continue from the last checkpoint (the run's own scene.toml: resume refuses another
# scene); a run killed before its first checkpoint starts again; otherwise a new run
if [ -f "$RUN/checkpoint/state.npz" ]; then
    SCENE_FILE=$RUN/scene.toml; AGAIN=--resume
elif [ -f "$RUN/run.json" ]; then
    SCENE_FILE=$SCENE; AGAIN=--overwrite
else
    SCENE_FILE=$SCENE; AGAIN=
fi
mkdir -p "$(dirname "$RUN")"

status=0
mpirun $MPI_OPTIONS -n "$RANKS" femxdem run "$SCENE_FILE" --out "$RUN" $AGAIN || status=$?
if [ -n "$NEXT" ]; then
    scancel "$NEXT"
fi
exit "$status"
