#!/usr/bin/env bash
# The full-budget comparison behind docs/results.md (resumable: rerun the same command to continue).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
# Round 2, the policy with its spatial coordinate head: IOBC vs the unguided baseline at 40 k steps, and the baseline
# again with twice the budget (when does it reach the levels IOBC reaches within 40 k steps?). $1: folder suffix.
round2() {
  $PY -m sb3_iobc.app.compare --timesteps 40000 --seeds 0 1 2 --workers 2 --variants iobc baseline --checkpoint-every 5000 \
    --out "experiments/out/spatial_head$1"
  $PY -m sb3_iobc.app.compare --timesteps 80000 --seeds 0 1 2 --workers 2 --variants baseline --checkpoint-every 5000 \
    --out "experiments/out/spatial_head${1}_baseline80k"
}
# The decay-length and beta ablations (Fig. 5, 6) with the spatial head. $1: folder suffix.
ablations() {
  $PY -m sb3_iobc.app.compare --timesteps 20000 --seeds 0 1 2 --workers 2 --variants decay_short decay_long beta_high beta_low \
    --checkpoint-every 5000 --out "experiments/out/ablations_spatial_head$1"
}
# One compare folder's level-3 tables (report.py --level3 and --claims into tables.md) and level-3 curves. $1: the
# folder; any further arguments: earlier folders whose arms the tables show beside it (named first, as report.py reads).
level3_report() {
  local out="$1"; shift
  { $PY experiments/report.py --level3 "$@" "$out"; $PY experiments/report.py --claims "$@" "$out"; } > "$out/tables.md"
  $PY experiments/level3_diagnosis.py curves "$out" --out "$out"
}
# The same after playing every model the folder kept on level 3 for 400 episodes (experiments/final_eval.py), so the
# tables carry the keep test on the final policies. Arguments as level3_report's.
final_level3_report() {
  $PY experiments/final_eval.py "$1" --levels 3 --episodes 400 --workers 2
  level3_report "$@"
}
# Each folder holds the runs made at the commit in its name (no name: before 6d35bb7). Later commits play different
# episodes or draw a different random stream, so a folder is reproduced by running this at its commit; at any other
# commit the same commands give new figures.
round2 ""          # the first round-2 runs
round2 _6d35bb7    # exact decoder speed-ups; sampling draws a different random stream
ablations ""       # at 6d35bb7
round2 _c21a827    # after the simulation was compiled (a few episodes differ from 6d35bb7's)
ablations _05048dd
# The first round, made before the spatial head existed: the same policy without it.
POOLED='{"spatial_head": false}'
$PY -m sb3_iobc.app.compare --timesteps 80000 --seeds 0 1 2 --workers 2 --policy-kwargs "$POOLED" --out experiments/out/main
$PY -m sb3_iobc.app.compare --timesteps 20000 --seeds 0 1 2 --workers 2 --variants decay_short decay_long beta_high beta_low \
  --policy-kwargs "$POOLED" --out experiments/out/ablations
$PY -m sb3_iobc.app.compare --timesteps 40000 --seeds 0 1 2 --workers 2 --variants iobc_repeating --policy-kwargs "$POOLED" \
  --out experiments/out/repeating
$PY -m sb3_iobc.app.compare --timesteps 80000 --seeds 0 1 2 --workers 2 --variants beta_small beta_half --policy-kwargs "$POOLED" \
  --out experiments/out/small_beta
# Cloning speed on one fixed level (constant β), without and with the spatial coordinate head, and the loss split by
# sentence position.
B="$PY experiments/bc_plateau.py --out experiments/out/bc_plateau"
$B --level 1 --steps 4000 --no-spatial-head
$B --level 2 --steps 8000 --no-spatial-head
$B --level 2 --steps 8000 --guide rule_agents:MoveToCenterAgent --no-spatial-head
$B --level 2 --steps 8000 --guide rule_agents:RepeatingMoveToCenterAgent --no-spatial-head
$B --level 1 --steps 4000 --hp '{"n_epochs": 10}' --no-spatial-head
$B --level 1 --steps 4000
$B --level 2 --steps 8000
$B --level 2 --steps 8000 --guide rule_agents:MoveToCenterAgent
D="$PY experiments/bc_diagnosis.py"
{
  for m in level1_default_pooled level2_default_pooled level1_default level2_default; do
    echo "$m"; $D "experiments/out/bc_plateau/$m.zip" --levels "${m:5:1}"
  done
  for m in level2_MoveToCenterAgent_pooled level2_MoveToCenterAgent; do
    echo "$m"; $D "experiments/out/bc_plateau/$m.zip" --levels 2 --guide rule_agents:MoveToCenterAgent
  done
} > experiments/out/bc_plateau/per_position.txt
# Issue #22 §2: adaptive beta against the linear schedule, 30 k steps, 3 seeds.
$PY -m sb3_iobc.app.compare --timesteps 30000 --seeds 0 1 2 --workers 2 --variants iobc adaptive_beta \
  --checkpoint-every 5000 --out experiments/out/adaptive_beta
# Issue #22 §3: RL experts on levels 4-5 and the rule guides routed into one agent by a guide table.
$PY experiments/distill.py --expert-steps 40000 --distill-steps 20000 --seeds 0 1 2 3 --episodes 100 --out experiments/out/distill
# ... and twice the distillation budget, the same experts (copied: mkdir -p experiments/out/distill_40k/eval &&
# cp -r experiments/out/distill/experts experiments/out/distill_40k/ &&
# cp experiments/out/distill/eval/{expert,rule}_* experiments/out/distill_40k/eval/)
$PY experiments/distill.py --expert-steps 40000 --distill-steps 40000 --seeds 0 1 2 3 --episodes 100 --workers 1 \
  --out experiments/out/distill_40k
# ... and with the consistent flanking guide on level 3 (the same copies into experiments/out/distill_consistent)
$PY experiments/distill.py --expert-steps 40000 --distill-steps 20000 --seeds 0 1 2 3 --episodes 100 --workers 1 \
  --level3-guide consistent_flanking --out experiments/out/distill_consistent
# Issue #22 §4: level 3 from 60 recorded flanking-guide episodes, against the online guide and no guide.
$PY experiments/demonstrations.py --episodes 60 --steps 10000 --seeds 0 1 2 --workers 2 --out experiments/out/demonstrations
# Issue #24 §1: the autoencoder-pretrained spatial encoder: none / frozen / fine-tuned, 3 seeds on level 2.
$PY experiments/encoder_pretraining.py --steps 4608 --jobs 2 --pretrain-samples 20000 --pretrain-epochs 4 --pretrain-threads 2
$PY experiments/encoder_pretraining.py --summary --plot docs/img/encoder_learning_curve.png

# Issue #19: learning unchanged by the faster token policy (levels 1-2 at the same steps), and the rejected
# 64-unit decoder GRU against 128 units at the same code.
$PY -m sb3_iobc.app.compare --timesteps 10000 --seeds 0 1 2 --workers 1 --variants iobc --out experiments/out/speed_19_final
$PY -m sb3_iobc.app.compare --timesteps 40000 --seeds 0 1 2 --workers 1 --variants iobc \
  --policy-kwargs '{"decoder_hidden_dim": 64}' --out experiments/out/decoder64_19
$PY -m sb3_iobc.app.compare --timesteps 10000 --seeds 0 1 2 --workers 1 --variants iobc \
  --policy-kwargs '{"decoder_hidden_dim": 128}' --out experiments/out/spatial_head_19_h128

# Issue #21 §1: the level-3 diagnosis: recorded curriculum runs re-read (no training), the flanking guide's online
# labels under four actors (13 s), and one instrumented curriculum run with the state-consistent guide (seed 0, ~5 min).
$PY experiments/level3_diagnosis.py curves experiments/out/spatial_head experiments/out/spatial_head_baseline80k \
  experiments/out/spatial_head_6d35bb7 experiments/out/spatial_head_6d35bb7_baseline80k \
  experiments/out/spatial_head_c21a827 experiments/out/spatial_head_c21a827_baseline80k \
  experiments/out/adaptive_beta --out experiments/out/level3_diagnosis
$PY experiments/level3_diagnosis.py labels --episodes 40 --out experiments/out/level3_diagnosis
$PY experiments/level3_diagnosis.py run --guide consistent --seed 0 --steps 30000 --out experiments/out/level3_diagnosis/runs
$PY experiments/level3_diagnosis.py plot-run experiments/out/level3_diagnosis/runs/iobc_consistent_s0.json \
  experiments/out/adaptive_beta/iobc_s0.json --out experiments/out/level3_diagnosis/runs/consistent_vs_original_s0.png


# Issue #21 §3: IOBC vs beta = 0 on two BabyAI tasks with the BabyAI bot as guide, 5 seeds (about 32 min on one core).
$PY experiments/babyai.py --tasks GoToRedBallGrey KeyCorridorS3R1 --steps 30720 61440 --seeds 0 1 2 3 4 \
  --out experiments/out/babyai
# Issue #21 §1, the fix's 5-seed test (20 runs of about 7 min each, 2 at a time; made at 18fa5d0), and its tables.
$PY -m sb3_iobc.app.compare --timesteps 40000 --seeds 0 1 2 3 4 --workers 2 \
  --variants iobc_consistent adaptive_consistent baseline iobc --checkpoint-every 5000 \
  --out experiments/out/level3_fix
level3_report experiments/out/level3_fix
# Issue #22 §3: the distillation with beta held at 2 (no hand-over to RL), the experts and their evaluations copied
# from experiments/out/distill as for distill_40k.
$PY experiments/distill.py --expert-steps 40000 --distill-steps 20000 --seeds 0 1 2 3 --episodes 100 --workers 2 \
  --final-beta 2 --out experiments/out/distill_constant
# ... and the first distillation's agents and experts evaluated again on 500 episodes per level (copied zips).
mkdir -p experiments/out/distill_eval500 && cp -r experiments/out/distill/{experts,distilled} experiments/out/distill_eval500/
$PY experiments/distill.py --expert-steps 40000 --distill-steps 20000 --seeds 0 1 2 3 --episodes 500 --sampled-only \
  --workers 2 --out experiments/out/distill_eval500
# ... and the student's level-4 share raised from 0.25 to 0.35 (level 5's lowered from 0.25 to 0.15), evaluated on the
# 500 episodes per level (the experts and their 500-episode evaluations copied from experiments/out/distill_eval500).
mkdir -p experiments/out/distill_level4/eval && cp -r experiments/out/distill_eval500/experts experiments/out/distill_level4/ \
  && cp experiments/out/distill_eval500/eval/{expert,rule}_* experiments/out/distill_level4/eval/
$PY experiments/distill.py --expert-steps 40000 --distill-steps 20000 --seeds 0 1 2 3 --episodes 500 --sampled-only \
  --workers 2 --level-probs 0.1 0.1 0.3 0.35 0.15 --out experiments/out/distill_level4
# ... the 40 k and the consistent-guide students evaluated again on 500 episodes per level (zips and the experts'
# 500-episode evaluations copied; level 3's consistent guide evaluated anew)
for n in 40k consistent; do
  O=experiments/out/distill_${n}_eval500; mkdir -p $O/eval && cp -r experiments/out/distill_$n/{experts,distilled} $O/
  cp experiments/out/distill_eval500/eval/expert_* experiments/out/distill_eval500/eval/rule_level{1,2}.json $O/eval/
done
cp experiments/out/distill_eval500/eval/rule_level3.json experiments/out/distill_40k_eval500/eval/
$PY experiments/distill.py --expert-steps 40000 --distill-steps 40000 --seeds 0 1 2 3 --episodes 500 --sampled-only \
  --workers 2 --out experiments/out/distill_40k_eval500
$PY experiments/distill.py --expert-steps 40000 --distill-steps 20000 --seeds 0 1 2 3 --episodes 500 --sampled-only \
  --workers 2 --level3-guide consistent_flanking --out experiments/out/distill_consistent_eval500
# ... and the adaptive hand-over: beta decays (over 10 k matched steps) only while the student wins every level at
# >= 90 % of its expert's 500-episode rate; 40 k steps (the experts and their evaluations copied as for distill_level4)
$PY experiments/distill.py --expert-steps 40000 --distill-steps 40000 --decay-steps 10000 --adaptive --seeds 0 1 2 3 \
  --episodes 500 --sampled-only --workers 2 --out experiments/out/distill_adaptive
# Issue #21 §1-2: the main comparison with the paper's curriculum start (3 open levels), 5 seeds, 80 k steps, and its
# tables (baseline seeds 0-1 resumed from checkpoints of the same command with --timesteps 120000; the baseline has no
# budget-dependent schedule).
$PY -m sb3_iobc.app.compare --timesteps 80000 --seeds 0 1 2 3 4 --workers 2 --variants baseline adaptive_consistent \
  --initial-levels 3 --checkpoint-every 5000 --out experiments/out/main_start3
{ $PY experiments/report.py --level3 experiments/out/main_start3; $PY experiments/report.py --claims experiments/out/main_start3; } \
  > experiments/out/main_start3/tables.md
# ... and the consistent guide with Fig. 5's short decay (beta over a quarter of the budget), the same start and budget
$PY -m sb3_iobc.app.compare --timesteps 80000 --seeds 0 1 2 3 4 --workers 2 --variants consistent_short \
  --initial-levels 3 --checkpoint-every 5000 --out experiments/out/main_start3
level3_report experiments/out/main_start3
# ... and the same short decay with the guided levels kept at 70 % of the episodes once level 4 opens (the share test)
$PY -m sb3_iobc.app.compare --timesteps 80000 --seeds 0 1 2 3 4 --workers 2 --variants consistent_short_share \
  --initial-levels 3 --checkpoint-every 5000 --out experiments/out/main_start3
level3_report experiments/out/main_start3
# Issue #22 §3: the per-level hand-over in the distillation (each level's beta falls only while the student matches that
# level's expert; the experts and their evaluations copied from distill_adaptive:
# mkdir -p experiments/out/distill_per_level/eval && cp -r experiments/out/distill_adaptive/experts experiments/out/distill_per_level/ &&
# cp experiments/out/distill_adaptive/eval/{expert,rule}_* experiments/out/distill_per_level/eval/)
$PY experiments/distill.py --expert-steps 40000 --distill-steps 40000 --decay-steps 10000 --adaptive --per-level \
  --seeds 0 1 2 3 --episodes 500 --sampled-only --workers 2 --out experiments/out/distill_per_level
# ... with a floor of 0.25 on every level's beta (experts and their evaluations copied the same way)
$PY experiments/distill.py --expert-steps 40000 --distill-steps 40000 --decay-steps 10000 --adaptive --per-level \
  --final-beta 0.25 --seeds 0 1 2 3 --episodes 500 --sampled-only --workers 2 --out experiments/out/distill_per_level_floor
# ... and the floor on levels 1, 2, 4 and 5 only (level 3's guide is one the student must outgrow)
$PY experiments/distill.py --expert-steps 40000 --distill-steps 40000 --decay-steps 10000 --adaptive --per-level \
  --level-final-beta 1=0.25 2=0.25 4=0.25 5=0.25 --seeds 0 1 2 3 --episodes 500 --sampled-only --workers 2 \
  --out experiments/out/distill_per_level_floor12_45
# ... the floor on every level with the consistent level-3 guide; experts trained again in a fresh checkout (the zips
# are not committed): with --expert-seed 0 they never learnt (sampled 0.04 on levels 4 and 5), so again with seed 1
$PY experiments/distill.py --expert-steps 40000 --distill-steps 40000 --decay-steps 10000 --adaptive --per-level \
  --final-beta 0.25 --level3-guide consistent_flanking --seeds 0 1 2 3 --episodes 500 --sampled-only --workers 2 \
  --out experiments/out/distill_per_level_floor_consistent
$PY experiments/distill.py --expert-steps 40000 --distill-steps 40000 --decay-steps 10000 --adaptive --per-level \
  --final-beta 0.25 --level3-guide consistent_flanking --seeds 0 1 2 3 --episodes 500 --sampled-only --workers 2 \
  --expert-seed 1 --out experiments/out/distill_per_level_floor_consistent_e1
# Issue #21 §1: level 3 after the hand-over, instrumented (sentence entropy, agreement with the consistent guide), the
# baseline and consistent_short replayed on this install, and the floor arm; each run is compare's, rows and all
for v in baseline consistent_short consistent_short_floor; do for s in 0 1 2 3 4; do
  $PY experiments/level3_diagnosis.py policy-run --variant $v --seed $s --steps 80000 --out experiments/out/level3_diagnosis/policy
done; done
$PY experiments/level3_diagnosis.py policy-table experiments/out/level3_diagnosis/policy
$PY experiments/report.py --level3 experiments/out/level3_diagnosis/policy > experiments/out/level3_diagnosis/policy/tables.md
$PY -m sb3_iobc.app.compare --summary-only --out experiments/out/level3_diagnosis/policy   # summary.json, results.csv, figures
# Issue #21 §1-2: the 3-level start past the baseline's censoring at 80 k: 160 k steps, the baseline and the floor arm
# with its decay fixed at 20 k steps (its first 80 k are consistent_short_floor's runs above, row for row)
$PY -m sb3_iobc.app.compare --timesteps 160000 --seeds 0 1 2 3 4 --workers 2 --variants baseline consistent_floor_20k \
  --initial-levels 3 --checkpoint-every 10000 --out experiments/out/start3_160k
$PY experiments/report.py --level3 experiments/out/start3_160k > experiments/out/start3_160k/tables.md
$PY experiments/report.py --claims experiments/out/start3_160k >> experiments/out/start3_160k/tables.md
$PY experiments/level3_diagnosis.py curves experiments/out/start3_160k --out experiments/out/start3_160k
# Issue #22 §3: the floor with the consistent level-3 guide and reversible clocks (β rises again on a level the student
# forgets); the seed-1 experts and their evaluations copied from distill_per_level_floor_consistent_e1
$PY experiments/distill.py --expert-steps 40000 --distill-steps 40000 --decay-steps 10000 --adaptive --per-level \
  --reversible --final-beta 0.25 --level3-guide consistent_flanking --seeds 0 1 2 3 --episodes 500 --sampled-only \
  --workers 2 --expert-seed 1 --out experiments/out/distill_per_level_floor_consistent_e1_rev
# ... and seed 1's student of distill_per_level_floor_consistent_e1 again (the same run: its final policy.pth is the
# recorded one) with a checkpoint every 5 120 steps, each evaluated on level 2 beside the clock's level-2 window
$PY experiments/distill.py --expert-steps 40000 --distill-steps 40000 --decay-steps 10000 --adaptive --per-level \
  --final-beta 0.25 --level3-guide consistent_flanking --seeds 1 --episodes 500 --sampled-only --workers 1 \
  --expert-seed 1 --checkpoint-every 5120 --stop-after distill --out experiments/out/distill_per_level_floor_consistent_e1_ckpt
$PY experiments/distill_checkpoints.py experiments/out/distill_per_level_floor_consistent_e1_ckpt --seed 1 --level 2 --episodes 100
# Issue #21 §1: the arm that keeps the guide only while the agent is below it (per-level adaptive clocks that run
# back, the consistent level-3 guide), the same start and budget, into the same folder (its tables name all three arms)
$PY -m sb3_iobc.app.compare --timesteps 160000 --seeds 0 1 2 3 4 --workers 2 --variants consistent_reversible_20k \
  --initial-levels 3 --checkpoint-every 10000 --out experiments/out/start3_160k
$PY experiments/report.py --level3 experiments/out/start3_160k > experiments/out/start3_160k/tables.md
$PY experiments/report.py --claims experiments/out/start3_160k >> experiments/out/start3_160k/tables.md
$PY experiments/level3_diagnosis.py curves experiments/out/start3_160k --out experiments/out/start3_160k
# Issue #21 §2: Fig. 5 (β = 2 decayed over 0.25 vs 0.75 of the budget) at the budget where the 3-level start's
# baseline passes level 3 in most seeds (160 k), 5 seeds (resumable: finished runs are kept); the intervals and the
# Fig. 9 measure beside the baseline of the same start and budget
$PY -m sb3_iobc.app.compare --timesteps 160000 --seeds 0 1 2 3 4 --workers 2 --variants decay_short decay_long \
  --initial-levels 3 --checkpoint-every 10000 --out experiments/out/start3_160k_fig5
$PY experiments/report.py experiments/out/start3_160k_fig5 > experiments/out/start3_160k_fig5/tables.md
$PY experiments/report.py --claims experiments/out/start3_160k experiments/out/start3_160k_fig5 \
  >> experiments/out/start3_160k_fig5/tables.md
# Issue #22 §3: the reversible floor run again with each level's equal share of the cloning term (--level-balance),
# the same seed-1 experts and their evaluations
O=experiments/out/distill_per_level_floor_consistent_e1_rev_bal; mkdir -p $O/experts $O/eval
cp experiments/out/distill_per_level_floor_consistent_e1_rev/experts/* $O/experts/
cp experiments/out/distill_per_level_floor_consistent_e1_rev/eval/{expert,rule}_* $O/eval/
$PY experiments/distill.py --expert-steps 40000 --distill-steps 40000 --decay-steps 10000 --adaptive --per-level \
  --reversible --level-balance --final-beta 0.25 --level3-guide consistent_flanking --seeds 0 1 2 3 --episodes 500 \
  --sampled-only --workers 2 --expert-seed 1 --out $O
# ... and every player evaluated again on 500 other episodes (seed 0's level 2 was at the bar on the first set)
$PY experiments/distill.py --expert-steps 40000 --distill-steps 40000 --decay-steps 10000 --adaptive --per-level \
  --reversible --level-balance --final-beta 0.25 --level3-guide consistent_flanking --seeds 0 1 2 3 --episodes 500 \
  --sampled-only --workers 2 --expert-seed 1 --eval-seed 950000 --out $O
# Issue #22 §3, the two fixes the last run named: a larger level-2 share of the episodes (from level 1's), then level
# 2's floor at 1.0; the seed-1 experts trained again here (their evaluations equal the recorded ones), the rule
# guides' evaluations copied
O=experiments/out/distill_e1_rev_bal_l2share; mkdir -p $O/eval $O/eval_seed950000
cp experiments/out/distill_per_level_floor_consistent_e1_rev/eval/rule_* $O/eval/
cp experiments/out/distill_per_level_floor_consistent_e1_rev_bal/eval_seed950000/rule_* $O/eval_seed950000/
$PY experiments/distill.py --expert-steps 40000 --distill-steps 40000 --decay-steps 10000 --adaptive --per-level \
  --reversible --level-balance --final-beta 0.25 --level3-guide consistent_flanking --seeds 0 1 2 3 --episodes 500 \
  --sampled-only --workers 2 --expert-seed 1 --level-probs 0.05 0.15 0.3 0.25 0.25 --out $O
O2=experiments/out/distill_e1_rev_bal_l2floor; mkdir -p $O2/experts $O2/eval $O2/eval_seed950000
cp $O/experts/* $O2/experts/ && cp $O/eval/{expert,rule}_* $O2/eval/
cp experiments/out/distill_per_level_floor_consistent_e1_rev_bal/eval_seed950000/{expert,rule}_* $O2/eval_seed950000/
for ES in 900000 950000; do
  $PY experiments/distill.py --expert-steps 40000 --distill-steps 40000 --decay-steps 10000 --adaptive --per-level \
    --reversible --level-balance --final-beta 0.25 --level-final-beta 2=1.0 --level3-guide consistent_flanking \
    --seeds 0 1 2 3 --episodes 500 --sampled-only --workers 2 --expert-seed 1 --eval-seed $ES --out $O2
done
# ... and the level-2 floor run with the student's learning rate annealed from 1e-3 to 0 over its budget (--final-lr 0);
# the experts and both sets' expert and guide evaluations copied
O3=experiments/out/distill_e1_rev_bal_l2floor_lr0; mkdir -p $O3/experts $O3/eval $O3/eval_seed950000
cp $O2/experts/* $O3/experts/ && cp $O2/eval/{expert,rule}_* $O3/eval/ && cp $O2/eval_seed950000/{expert,rule}_* $O3/eval_seed950000/
for ES in 900000 950000; do
  $PY experiments/distill.py --expert-steps 40000 --distill-steps 40000 --decay-steps 10000 --adaptive --per-level \
    --reversible --level-balance --final-beta 0.25 --level-final-beta 2=1.0 --level3-guide consistent_flanking \
    --seeds 0 1 2 3 --episodes 500 --sampled-only --workers 2 --expert-seed 1 --final-lr 0 --eval-seed $ES --out $O3
done
# ... and the same run with a larger student budget, 60 k steps (the experts took 80 k together); run on another
# machine, so the seed-1 experts, their evaluations and the guides' are made again in the new folder; a third set of
# evaluation episodes (seeds from 1 000 000), decided after the first two put one cell at the bar
O4=experiments/out/distill_e1_l2floor_lr0_60k
for ES in 900000 950000 1000000; do
  $PY experiments/distill.py --expert-steps 40000 --distill-steps 60000 --decay-steps 10000 --adaptive --per-level \
    --reversible --level-balance --final-beta 0.25 --level-final-beta 2=1.0 --level3-guide consistent_flanking \
    --seeds 0 1 2 3 --episodes 500 --sampled-only --workers 2 --expert-seed 1 --final-lr 0 --eval-seed $ES --out $O4
done
# Issue #21 §2: Fig. 6 (β = 4 vs β = 1, both decayed over a quarter of the budget) at the same start and budget
$PY -m sb3_iobc.app.compare --timesteps 160000 --seeds 0 1 2 3 4 --workers 2 --variants beta_high beta_low \
  --initial-levels 3 --checkpoint-every 10000 --out experiments/out/start3_160k_fig6
$PY experiments/report.py experiments/out/start3_160k_fig6 > experiments/out/start3_160k_fig6/tables.md
$PY experiments/report.py --claims experiments/out/start3_160k experiments/out/start3_160k_fig6 \
  >> experiments/out/start3_160k_fig6/tables.md
# Issue #21 §2: the 1-level start at 200 k steps (the baseline passes level 3 in every seed), 5 seeds, and its tables;
# recorded at e91e9d9, with the reversible clock uncapped (from d702752 on the arm's clock stops at decay_steps)
$PY -m sb3_iobc.app.compare --timesteps 200000 --seeds 0 1 2 3 4 --workers 2 --variants baseline consistent_reversible_20k \
  --initial-levels 1 --checkpoint-every 10000 --out experiments/out/start1_200k
level3_report experiments/out/start1_200k
# ... and the same arm with the reversible clock capped at decay_steps (d702752; run at 25f1f22, seed 4 at 4e864fa),
# into its own folder; its tables against start1_200k's baseline and uncapped arm
$PY -m sb3_iobc.app.compare --timesteps 200000 --seeds 0 1 2 3 4 --workers 2 --variants consistent_reversible_20k \
  --initial-levels 1 --checkpoint-every 10000 --out experiments/out/start1_200k_capped
level3_report experiments/out/start1_200k_capped experiments/out/start1_200k
# Issue #21 §1: the 3-level start at 160 k again (baseline and the reversible arm, its clock capped) with every
# trained model kept, and each final policy played on level 3 for 400 episodes (sampled actions) for the keep bar;
# the tables against the earlier folder's runs too (its arms named [start3_160k_models] here)
$PY -m sb3_iobc.app.compare --timesteps 160000 --seeds 0 1 2 3 4 --workers 2 --variants baseline \
  consistent_reversible_20k --initial-levels 3 --checkpoint-every 10000 --save-models --out experiments/out/start3_160k_models
final_level3_report experiments/out/start3_160k_models experiments/out/start3_160k
# ... and the lever that left: the same reversible arm with the guided levels kept at 70 % of the episodes once level 4
# opens (consistent_reversible_20k_share), beside a baseline of the same machine (a new machine replays the recorded
# runs for about 20 rollouts only), every model kept and measured on level 3
$PY -m sb3_iobc.app.compare --timesteps 160000 --seeds 0 1 2 3 4 --workers 2 --variants baseline \
  consistent_reversible_20k_share --initial-levels 3 --checkpoint-every 10000 --save-models \
  --out experiments/out/start3_160k_share
final_level3_report experiments/out/start3_160k_share experiments/out/start3_160k_models
# ... and the reversible arm and the baseline with the learning rate annealed to 0 for both (lin_1e-3), same measure
$PY -m sb3_iobc.app.compare --timesteps 160000 --seeds 0 1 2 3 4 --workers 2 --variants baseline \
  consistent_reversible_20k --initial-levels 3 --checkpoint-every 10000 --save-models \
  --hyperparams learning_rate:lin_1e-3 --out experiments/out/start3_160k_lr0
final_level3_report experiments/out/start3_160k_lr0
# ... and the consolidation guide: the capped reversible arm with level 3 guided, once passed, by the agent's own
# policy at the pass (consistent_reversible_20k_self), measured the same way; its baseline is start3_160k_share's
# (this machine replayed that folder's baseline seed 0 exactly, all 625 rollouts)
$PY -m sb3_iobc.app.compare --timesteps 160000 --seeds 0 1 2 3 4 --workers 2 --variants consistent_reversible_20k_self \
  --initial-levels 3 --checkpoint-every 10000 --save-models --out experiments/out/start3_160k_self
final_level3_report experiments/out/start3_160k_self experiments/out/start3_160k_share
$PY experiments/final_eval.py experiments/out/start3_160k_self --levels 3 --episodes 400 --workers 2 --level-guide 3
# ... and the same arm with the learning rate annealed to 0, against both baselines (annealed and constant-rate)
$PY -m sb3_iobc.app.compare --timesteps 160000 --seeds 0 1 2 3 4 --workers 2 --variants consistent_reversible_20k_self \
  --initial-levels 3 --checkpoint-every 10000 --save-models --hyperparams learning_rate:lin_1e-3 \
  --out experiments/out/start3_160k_self_lr0
final_level3_report experiments/out/start3_160k_self_lr0 experiments/out/start3_160k_share experiments/out/start3_160k_lr0
$PY experiments/final_eval.py experiments/out/start3_160k_self_lr0 --levels 3 --episodes 400 --workers 2 --level-guide 3
# ... the copies played greedily (not a lever: greedy play is below sampled play in 5 of the 10 copies)
for d in start3_160k_self start3_160k_self_lr0; do
  $PY experiments/final_eval.py experiments/out/$d --levels 3 --episodes 400 --workers 2 --level-guide 3 \
    --deterministic --tag greedy
done
# ... and the annealed copy arm with the copy measured on 100 episodes of its own and replaced by a better policy
# (LevelGuideEvalCallback: consistent_reversible_20k_self_eval), against both baselines
$PY -m sb3_iobc.app.compare --timesteps 160000 --seeds 0 1 2 3 4 --workers 2 \
  --variants consistent_reversible_20k_self_eval --initial-levels 3 --checkpoint-every 10000 --save-models \
  --hyperparams learning_rate:lin_1e-3 --out experiments/out/start3_160k_self_eval_lr0
$PY experiments/final_eval.py experiments/out/start3_160k_self_eval_lr0 --levels 3 --episodes 400 --workers 2 --level-guide 3
final_level3_report experiments/out/start3_160k_self_eval_lr0 experiments/out/start3_160k_share experiments/out/start3_160k_lr0 \
  experiments/out/start3_160k_self_lr0
$PY experiments/report.py --level3 --plain-baseline experiments/out/start3_160k_share experiments/out/start3_160k_lr0 \
  experiments/out/start3_160k_self_lr0 experiments/out/start3_160k_self_eval_lr0 >> experiments/out/start3_160k_self_eval_lr0/tables.md
# ... and the constant-rate baseline given 240 k steps (the arm's 160 k plus about its evaluation episodes' steps)
$PY -m sb3_iobc.app.compare --timesteps 240000 --seeds 0 1 2 3 4 --workers 2 --variants baseline --initial-levels 3 \
  --checkpoint-every 10000 --save-models --out experiments/out/start3_240k_baseline
$PY experiments/final_eval.py experiments/out/start3_240k_baseline --levels 3 --episodes 400 --workers 2
$PY experiments/report.py --level3 experiments/out/start3_240k_baseline experiments/out/start3_160k_self_eval_lr0 \
  > experiments/out/start3_240k_baseline/tables.md
