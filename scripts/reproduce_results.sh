#!/usr/bin/env bash
# The results tables of results/README.md, in the order they were run, from committed code,
# weights and seeds. Each command resumes where it stopped if interrupted. About 1.5 h on the
# project's 2-core machine (the timings of each step are in results/README.md).
#   bash scripts/reproduce_results.sh            # everything
#   bash scripts/reproduce_results.sh table1     # one step: table1, table2_biased, literal,
#                                      # centering, teacher, table2 (= all of Table II),
#                                      # interactive (results/interactive, round 1),
#                                      # interactive_table2 (Table II on that traffic),
#                                      # interactive_table3 (Table III, S = 8, and the teacher),
#                                      # interactive_rounds (rounds 2 - 4: data, training, rows),
#                                      # interactive_real (real traffic, log replay: shipped),
#                                      # interactive_more (cooperative Table I, Table III
#                                      # S = 4, the ablations; on the interactive traffic),
#                                      # interactive_round5 (DAgger on the contingency
#                                      # planner's states and push-abort data),
#                                      # interactive_grid (the Table I grid without the
#                                      # teacher in one command: its wall time)
set -euo pipefail
cd "$(dirname "$0")/.."
EVAL_NOW=".venv/bin/iann-mppi eval --workers 2"
# The tables below the interactive step were made in the previous scenario (per-step yield
# redraws, equal gaps: sim_node.config.per_step_scenario); the default traffic is now the
# interactive one. A folder made before the switch records another sim params file in its
# fingerprint, so `eval` refuses to add to it: rerun such a step into a new --out.
EVAL="$EVAL_NOW --sim-set scenario.behaviors.probabilistic.yield_model=per_step \
    --sim-set scenario.behaviors.uncooperative.gap_draw_max=0.0"
LITERAL="--set planner.sampling.sigma_order=steering_acceleration"
step="${1:-all}"

# Seed a Table II folder with the spline-prior-on rows of a Table I folder: they are the same
# episodes (same seeds, same configuration), so the eval's resume skips them instead of
# running them again. Only rows of the given predictor are copied.
seed_from() {  # seed_from SOURCE_DIR TARGET_DIR PREDICTOR
    mkdir -p "$2"
    [ -s "$2/episodes.csv" ] && return 0
    .venv/bin/python - "$1/episodes.csv" "$2/episodes.csv" "$3" <<'PY'
import sys
from pathlib import Path
from iann_mppi_ros.tools.eval.results import CsvAppender, read_rows
src, dst, predictor = sys.argv[1:]
out = CsvAppender(Path(dst))
for row in read_rows(Path(src)):
    if row["predictor"] == predictor and row["spline_prior"] == "on":
        out.write(row)
out.close()
PY
}
if [[ $step == all || $step == table1 ]]; then
    $EVAL --predictors student,cv,idm --runs 100 --out results/table1 --plots
fi
if [[ $step == all || $step == teacher ]]; then
    # The SGAN teacher costs ~10x the student per step on a CPU: fewer runs (results/README.md).
    $EVAL --predictors teacher --runs 10 --out results/table1_teacher
fi
if [[ $step == all || $step == literal ]]; then
    $EVAL --predictors student,cv --runs 100 --out results/table1_sigma_literal $LITERAL
fi
if [[ $step == all || $step == centering ]]; then
    # Ablation of the reading choice that fixes the stall: the paper's nearest-lane centering.
    $EVAL --predictors student,cv --behaviors probabilistic --runs 100 \
        --out results/ablation_lane_centering --set planner.cost.lane_centering=nearest
fi
if [[ $step == all || $step == table2 || $step == table2_biased ]]; then
    seed_from results/table1 results/table2 student
    $EVAL --predictors student --spline-prior both --runs 100 --out results/table2
fi
if [[ $step == all || $step == table2 || $step == table2_variants ]]; then
    # The no-spline variants in probabilistic traffic only (machine time; results/README.md).
    $EVAL --predictors student --behaviors probabilistic --spline-prior off --runs 100 \
        --out results/table2_importance --set planner.sampling.weighting=importance
    $EVAL --predictors student --behaviors probabilistic --spline-prior off --runs 100 \
        --out results/table2_sigma_literal $LITERAL
fi
if [[ $step == all || $step == table3 ]]; then
    # Table III (issue 15): the stochastic student's risk over S sampled futures, every
    # behavior. The deterministic column is Table I's student (the same episodes and seeds).
    # CVaR at 0.9 with S <= 10 is the worst scenario (core/planner_config.py: RiskConfig).
    for s in 4 8; do
        for aggregate in expectation cvar; do
            $EVAL --predictors student_stochastic --runs 100 --out results/table3/s${s}_${aggregate} \
                --set planner.risk.samples=$s --set planner.risk.aggregate=$aggregate
        done
    done
    .venv/bin/iann-mppi eval-compare --out results/table3/summary.md \
        "student (S = 1)=results/table1:student" \
        "S = 4, expectation=results/table3/s4_expectation:student_stochastic" \
        "S = 4, CVaR 0.9=results/table3/s4_cvar:student_stochastic" \
        "S = 8, expectation=results/table3/s8_expectation:student_stochastic" \
        "S = 8, CVaR 0.9=results/table3/s8_cvar:student_stochastic"
fi
if [[ $step == all || $step == interactive ]]; then
    # The interactive traffic (results/interactive/README.md, round 1; the shipped weights).
    I=results/interactive
    TWO_MODE="--set planner.modes.enabled=true --set planner.modes.safety=chance \
        --set planner.modes.chance_epsilon=0.05"
    for b in probabilistic uncooperative; do
        $EVAL_NOW --predictors cv,idm_oracle --runs 100 --behaviors $b --out $I/table1_$b
        $EVAL_NOW --predictors student --runs 100 --behaviors $b --out $I/table1_${b}_student
        $EVAL_NOW --predictors student_modes --runs 100 --behaviors $b \
            --out $I/table1_${b}_two_mode $TWO_MODE
        .venv/bin/iann-mppi eval-compare --out $I/table1_${b}_vs_cv.md "cv=$I/table1_$b:cv" \
            "idm_oracle=$I/table1_$b:idm_oracle" "student=$I/table1_${b}_student:student" \
            "two-mode (chance 0.05)=$I/table1_${b}_two_mode:student_modes"
    done
    $EVAL_NOW --predictors student_modes --runs 100 --behaviors probabilistic \
        --out $I/table1_probabilistic_two_mode_expectation \
        --set planner.modes.enabled=true --set planner.modes.safety=expectation
    $EVAL_NOW --predictors idm_modes --runs 100 --behaviors probabilistic \
        --out $I/table1_probabilistic_idm_modes $TWO_MODE
    .venv/bin/iann-mppi response-probe --predictors cv idm_oracle idm_modes student \
        student_modes --episodes 20 --out $I/response_probe.json
fi
if [[ $step == all || $step == interactive_table2 ]]; then
    # Table II on the interactive traffic (the shipped weights): the spline-on rows are the
    # interactive Table I's student rows (the same episodes), the spline-off rows run here.
    I=results/interactive
    for b in probabilistic uncooperative; do
        seed_from $I/table1_${b}_student $I/table2_$b student
        $EVAL_NOW --predictors student --spline-prior both --runs 100 --behaviors $b \
            --out $I/table2_$b
    done
fi
if [[ $step == all || $step == interactive_table3 ]]; then
    # Table III on the interactive traffic (the shipped weights), S = 8 only (machine time),
    # and the teacher row: 10 runs per behavior (table1_teacher), then 100 (table1_teacher_100,
    # a new folder: the planner configuration gained the lane-keeping keys since, which changes
    # the fingerprint though merge episodes never use them). ~10x the student's step on a CPU,
    # about 45 min per behavior with 2 workers here; the probabilistic row first, so an
    # interrupted run has its summary, then both rows, resuming.
    I=results/interactive
    for b in probabilistic uncooperative; do
        for aggregate in expectation cvar; do
            $EVAL_NOW --predictors student_stochastic --runs 100 --behaviors $b \
                --out $I/table3_$b/s8_$aggregate --set planner.risk.samples=8 \
                --set planner.risk.aggregate=$aggregate
        done
        .venv/bin/iann-mppi eval-compare --out $I/table3_$b/summary.md \
            "student (S = 1)=$I/table1_${b}_student:student" \
            "S = 8, expectation=$I/table3_$b/s8_expectation:student_stochastic" \
            "S = 8, CVaR 0.9=$I/table3_$b/s8_cvar:student_stochastic"
    done
    $EVAL_NOW --predictors teacher --runs 10 --behaviors probabilistic,uncooperative \
        --out $I/table1_teacher
    T=$I/table1_teacher_100
    $EVAL_NOW --predictors teacher --runs 100 --behaviors probabilistic --out $T
    $EVAL_NOW --predictors teacher --runs 100 --behaviors probabilistic,uncooperative --out $T
    for b in probabilistic uncooperative; do
        .venv/bin/iann-mppi eval-compare --out $T/vs_cv_student_$b.md \
            "cv=$I/table1_$b:cv" "student=$I/table1_${b}_student:student" "teacher=$T:teacher"
        .venv/bin/iann-mppi eval-compare --out $T/vs_student_$b.md \
            "student=$I/table1_${b}_student:student" "teacher=$T:teacher"
    done
fi
if [[ $step == all || $step == interactive_rounds ]]; then
    # Rounds 2 - 4 of results/interactive/README.md. The shipped weights are round 1's (the
    # start of every round); each training reproduces the committed results/interactive/round*/
    # weights for the same seed and thread count, which the rows below evaluate.
    I=results/interactive
    B=build/round2
    TWO_MODE="--set planner.modes.enabled=true --set planner.modes.safety=chance \
        --set planner.modes.chance_epsilon=0.05"
    CONTINGENCY="$TWO_MODE --set planner.modes.no_yield_steps=4"
    EXPLORE="--explore-steer 0.03 --explore-accel 0.2 --explore-speed 0.3 --workers 2"
    mkdir -p $B
    [ -d $B/weights_round1 ] || cp -r iann_mppi_ros/predictors/weights $B/weights_round1
    [ -f $B/planner_cv.pt ] || .venv/bin/iann-mppi data generate --policy planner \
        --predictor cv $EXPLORE --episodes 60 --seed 21000 -o $B/planner_cv.pt
    [ -f $B/planner_two_mode.pt ] || .venv/bin/iann-mppi data generate --policy planner \
        --predictor student_modes --weights $B/weights_round1 $TWO_MODE $EXPLORE \
        --episodes 120 --seed 20000 -o $B/planner_two_mode.pt
    ROUND="--init-from $B/weights_round1 --from-episodes $B/planner_two_mode.pt \
        --from-episodes $B/planner_cv.pt --teacher-iterations 300 --student-iterations 500 \
        --noise-iterations 100"
    .venv/bin/iann-mppi train --out build/train_round2 $ROUND --modes-iterations 1500 \
        --no-counterfactual-yields
    .venv/bin/iann-mppi train --out build/train_round3 $ROUND --modes-iterations 1500
    .venv/bin/iann-mppi train --out build/train_round3b $ROUND --modes-iterations 6000
    .venv/bin/iann-mppi train --out build/train_round4 $ROUND --modes-iterations 6000 \
        --from-import "$(.venv/bin/python -c 'from iann_mppi_ros.tools.data.cli import scenarios_dir; print(scenarios_dir())')" \
        --holdout-groups events --import-share 0.25
    R2=$I/round2/weights R3=$I/round3/weights R3B=$I/round3b/weights R4=$I/round4/weights
    $EVAL_NOW --predictors student --weights $R2 --runs 100 --behaviors probabilistic \
        --out $I/round2/table1_probabilistic_student
    $EVAL_NOW --predictors student_modes --weights $R2 --runs 100 --behaviors probabilistic \
        --out $I/round2/table1_probabilistic_two_mode $TWO_MODE
    .venv/bin/iann-mppi response-probe --predictors student_modes --weights $R3 --episodes 20 \
        --out $I/round3/response_probe.json
    for b in probabilistic uncooperative; do
        $EVAL_NOW --predictors student_modes --weights $R3 --runs 100 --behaviors $b \
            --out $I/round3/table1_${b}_two_mode $TWO_MODE
    done
    $EVAL_NOW --predictors student_modes --weights $R3 --runs 100 --behaviors probabilistic \
        --out $I/round3/table1_probabilistic_two_mode_expectation \
        --set planner.modes.enabled=true --set planner.modes.safety=expectation
    .venv/bin/iann-mppi response-probe --predictors student_modes --weights $R3B --episodes 20 \
        --out $I/round3b/response_probe.json
    for b in probabilistic uncooperative; do
        $EVAL_NOW --predictors student_modes --weights $R3B --runs 100 --behaviors $b \
            --out $I/round3b/table1_${b}_contingency $CONTINGENCY
    done
    $EVAL_NOW --predictors student_modes --weights $R3B --runs 100 --behaviors probabilistic \
        --out $I/round3b/table1_probabilistic_two_mode $TWO_MODE
    .venv/bin/iann-mppi data benchmark --weights $R4 --predictors cv,idm,teacher,student \
        --held-out-only --out $I/round4/real_traffic
    for b in probabilistic uncooperative; do
        $EVAL_NOW --predictors student --weights $R4 --runs 100 --behaviors $b \
            --out $I/round4/table1_${b}_student
    done
fi
if [[ $step == all || $step == interactive_real ]]; then
    # The shipped weights on real traffic (after `iann-mppi data fetch`).
    .venv/bin/iann-mppi data benchmark --predictors cv,idm,student \
        --out results/interactive/real_traffic
    .venv/bin/iann-mppi data replay --predictors cv,student --out results/interactive/log_replay
fi
if [[ $step == all || $step == interactive_more ]]; then
    # What the interactive tables lacked (results/interactive/README.md, "Cooperative Table I,
    # Table III S = 4 and the ablations"), in this order; the shipped weights except the
    # two-mode row (round 3b, its contingency settings).
    I=results/interactive
    CONTINGENCY="--set planner.modes.enabled=true --set planner.modes.safety=chance \
        --set planner.modes.chance_epsilon=0.05 --set planner.modes.no_yield_steps=4"
    $EVAL_NOW --predictors cv,idm_oracle,student --runs 100 --behaviors cooperative \
        --out $I/table1_cooperative
    $EVAL_NOW --predictors student_modes --weights $I/round3b/weights --runs 100 \
        --behaviors cooperative --out $I/table1_cooperative_contingency $CONTINGENCY
    .venv/bin/iann-mppi eval-compare --out $I/table1_cooperative_vs_cv.md \
        "cv=$I/table1_cooperative:cv" "idm_oracle=$I/table1_cooperative:idm_oracle" \
        "student=$I/table1_cooperative:student" \
        "two-mode (contingency, round 3b)=$I/table1_cooperative_contingency:student_modes"
    for b in probabilistic uncooperative; do
        for aggregate in expectation cvar; do
            $EVAL_NOW --predictors student_stochastic --runs 100 --behaviors $b \
                --out $I/table3_$b/s4_$aggregate --set planner.risk.samples=4 \
                --set planner.risk.aggregate=$aggregate
        done
        .venv/bin/iann-mppi eval-compare --out $I/table3_$b/summary.md \
            "student (S = 1)=$I/table1_${b}_student:student" \
            "S = 4, expectation=$I/table3_$b/s4_expectation:student_stochastic" \
            "S = 4, CVaR 0.9=$I/table3_$b/s4_cvar:student_stochastic" \
            "S = 8, expectation=$I/table3_$b/s8_expectation:student_stochastic" \
            "S = 8, CVaR 0.9=$I/table3_$b/s8_cvar:student_stochastic"
    done
    $EVAL_NOW --predictors student,cv --behaviors probabilistic --runs 100 \
        --out $I/ablation_lane_centering --set planner.cost.lane_centering=nearest
    $EVAL_NOW --predictors student,cv --behaviors probabilistic,uncooperative --runs 100 \
        --out $I/table1_sigma_literal $LITERAL
    $EVAL_NOW --predictors student --behaviors probabilistic --spline-prior off --runs 100 \
        --out $I/table2_importance --set planner.sampling.weighting=importance
    $EVAL_NOW --predictors student --behaviors probabilistic --spline-prior off --runs 100 \
        --out $I/table2_sigma_literal $LITERAL
    # Each ablation against the default rows of the same seeds (the first label: the reference).
    default_of() {  # default_of BEHAVIOR PREDICTOR: the Table I folder of that default row
        if [[ $2 == cv ]]; then echo "$I/table1_$1"; else echo "$I/table1_$1_student"; fi
    }
    for p in cv student; do
        .venv/bin/iann-mppi eval-compare --out $I/ablation_lane_centering/vs_default_$p.md \
            "$p=$(default_of probabilistic $p):$p" "$p, nearest=$I/ablation_lane_centering:$p"
        for b in probabilistic uncooperative; do
            .venv/bin/iann-mppi eval-compare --out $I/table1_sigma_literal/vs_default_${b}_$p.md \
                "$p=$(default_of $b $p):$p" "$p, Sigma literal=$I/table1_sigma_literal:$p"
        done
    done
    # (eval-compare reads spline-prior-on rows only: the Table II variants are read from their
    # own summaries, against table2_probabilistic's spline-off rows.)
fi
if [[ $step == all || $step == interactive_round5 ]]; then
    # Round 5 of results/interactive/README.md: round 3b's training plus episodes driven by the
    # round-3b contingency planner and scripted push-abort episodes; the probe and its rows.
    I=results/interactive
    B=build/round2
    CONTINGENCY="--set planner.modes.enabled=true --set planner.modes.safety=chance \
        --set planner.modes.chance_epsilon=0.05 --set planner.modes.no_yield_steps=4"
    EXPLORE="--explore-steer 0.03 --explore-accel 0.2 --explore-speed 0.3 --workers 2"
    R3B=$I/round3b/weights R5=$I/round5/weights
    [ -f $B/planner_contingency_r3b.pt ] || .venv/bin/iann-mppi data generate --policy planner \
        --predictor student_modes --weights $R3B $CONTINGENCY $EXPLORE --episodes 120 \
        --seed 22000 -o $B/planner_contingency_r3b.pt
    [ -f $B/push_abort.pt ] || .venv/bin/iann-mppi data generate --policy scripted \
        --push-abort-share 1 --episodes 100 --seed 23000 --workers 2 -o $B/push_abort.pt
    .venv/bin/iann-mppi train --out build/train_round5 --init-from $R3B \
        --from-episodes $B/planner_two_mode.pt --from-episodes $B/planner_cv.pt \
        --from-episodes $B/planner_contingency_r3b.pt --from-episodes $B/push_abort.pt \
        --teacher-iterations 300 --student-iterations 500 --noise-iterations 100 \
        --modes-iterations 6000
    mkdir -p $I/round5 && { [ -d $R5 ] || cp -r build/train_round5/weights $R5; }
    .venv/bin/iann-mppi response-probe --predictors student_modes --weights $R5 --episodes 20 \
        --out $I/round5/response_probe.json
    for b in probabilistic uncooperative; do
        $EVAL_NOW --predictors student_modes --weights $R5 --runs 100 --behaviors $b \
            --out $I/round5/table1_${b}_contingency $CONTINGENCY
    done
fi
if [[ $step == all || $step == interactive_grid ]]; then
    # The interaction issue's time target: Table I's grid without the teacher (cv, IDM oracle,
    # student x 3 behaviors x 100 seeds) in one command; the same episodes as the rows above.
    $EVAL_NOW --predictors cv,idm_oracle,student --runs 100 \
        --behaviors probabilistic,uncooperative,cooperative --out results/interactive/grid_timing
fi
