# Two entry points a newcomer needs: `make demo` (the main comparison study) and
# `make test` (the default test suite). Both create the virtual environment first.
PY ?= python3
# One BLAS thread per process: the studies and trainers parallelise over processes, and
# threaded BLAS on short vectors was measured far slower on this 2-core machine.
export OPENBLAS_NUM_THREADS ?= 1
VENV := .venv
VPY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test test-all lint bench reproduce results swap-stage1 critic-swap actor-swap rng-swap replay-swap stage2-demos clean-venv

$(STAMP): pyproject.toml
	test -x $(VPY) || $(PY) -m venv $(VENV)
	$(VPY) -m pip install --quiet --upgrade pip
	# CPU build of torch from this machine's disk; must precede the rest (see README).
	$(VPY) -m pip install --quiet torch==2.13.0
	$(VPY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(VPY) -m studies.compare

test: $(STAMP)
	$(VPY) -m pytest -q

test-all: $(STAMP)
	$(VPY) -m pytest -q -m ''

lint: $(STAMP)
	$(VPY) -m ruff check .

bench: $(STAMP)
	$(VPY) -m studies.bench_env
	$(VPY) -m studies.bench_controllers
	$(VPY) -m studies.bench_restricted

# Retrain and reinstall every shipped policy (learners/pretrained/), two at a time: the
# default recipes, then the named ones (learners.reproduce.NAMED_RECIPES); gamma997's CAC
# and forward_entropy's alone, as their shipped runs were trained and timed.
reproduce: $(STAMP)
	$(VPY) -m learners.reproduce
	$(VPY) -m learners.reproduce --recipe paper
	$(VPY) -m learners.reproduce --recipe gamma997 --methods cac --jobs 1
	$(VPY) -m learners.reproduce --recipe gamma997 --methods unrestricted,goal_only,balanced,safety_only
	$(VPY) -m learners.reproduce --recipe forward_entropy --jobs 1

# The results of the README and docs/auv2d_experiments.md, command for command (each study
# resumes if interrupted).
results: $(STAMP)
	$(VPY) -m studies.compare --full --envs safenav/Nav2D-v0 \
	    --methods nominal,cbf_qp,mpc_cbf,cac,cac+shield,safety_only,goal_only,balanced,unrestricted \
	    --out results/compare_nav500
	$(VPY) -m studies.compare --full --envs safenav/AUV2D-v0 --methods nominal,cbf_qp \
	    --out results/compare_auv500_filters
	$(VPY) -m studies.compare --full --envs safenav/AUV2D-v0 \
	    --methods cac,cac+shield,safety_only,goal_only,balanced,unrestricted \
	    --out results/compare_auv500_learned
	$(VPY) -m studies.compare --envs safenav/AUV2D-v0 --methods mpc_cbf --episodes 500 \
	    --out results/compare_auv_mpc
	$(VPY) -m studies.collisions results/compare_auv500_learned
	$(VPY) -m studies.robustness --envs safenav/AUV2D-v0 \
	    --methods nominal,cbf_qp,mpc_cbf,cac,cac+shield,safety_only,goal_only,balanced,unrestricted \
	    --workers 2 --out results/robustness_auv
	$(VPY) -m studies.compare --config studies/configs/compare_auv_paper.toml --full \
	    --out results/compare_auv500_paper
	$(VPY) -m studies.collisions results/compare_auv500_paper
	$(VPY) -m studies.compare --config studies/configs/compare_auv_gamma997.toml --full \
	    --out results/compare_auv500_gamma997
	$(VPY) -m studies.collisions results/compare_auv500_gamma997
	$(VPY) -m studies.ablations --config studies/configs/auv_sensing.toml --train-missing
	$(VPY) -m studies.collisions results/auv_sensing
	$(VPY) -m studies.ablations --config studies/configs/auv_seeds.toml --train-missing
	$(VPY) -m studies.collisions results/auv_seeds
	$(VPY) -m studies.ablations --config studies/configs/auv_delta.toml --train-missing
	$(VPY) -m studies.ablations --config studies/configs/auv_current.toml --train-missing --workers 2
	$(VPY) -m studies.collisions results/auv_current
	$(VPY) -m studies.ablations --config studies/configs/auv_guard.toml --train-missing --workers 2
	$(VPY) -m studies.collisions results/auv_guard
	$(VPY) -m studies.ablations --config studies/configs/auv_starts.toml --train-missing --workers 2
	$(VPY) -m studies.ablations --config studies/configs/auv_budget.toml --train-missing --workers 2
	$(VPY) -m studies.ablations --config studies/configs/auv_snapshots.toml
	$(VPY) -m studies.ablations --config studies/configs/auv_select.toml --train-missing --workers 2
	$(VPY) -m studies.select "results/auv_budget/policies/AUV2D-v0/guard=0.05+dvl, S2=1.2M, seed 2/cac"
	$(VPY) -m studies.select "results/auv_select/policies/AUV2D-v0/seed 0/cac"
	$(VPY) -m studies.select "results/auv_select/policies/AUV2D-v0/seed 1/cac"
	$(VPY) -m learners.averaging "results/auv_budget/policies/AUV2D-v0/guard=0.05+dvl, S2=1.2M, seed 2/cac"
	$(VPY) -m learners.averaging "results/auv_select/policies/AUV2D-v0/seed 0/cac"
	$(VPY) -m learners.averaging "results/auv_select/policies/AUV2D-v0/seed 1/cac"
	$(VPY) -m studies.ablations --config studies/configs/auv_deploy.toml
	$(VPY) -m studies.collisions results/auv_deploy
	$(VPY) -m studies.ablations --config studies/configs/auv_memory.toml --train-missing --workers 2
	$(VPY) -m learners.averaging "results/auv_memory/policies/AUV2D-v0/seed 0/cac"
	$(VPY) -m learners.averaging "results/auv_memory/policies/AUV2D-v0/seed 1/cac"
	$(VPY) -m studies.ablations --config studies/configs/auv_memory.toml
	$(VPY) -m studies.collisions results/auv_memory
	$(VPY) -m studies.ablations --config studies/configs/auv_explore.toml --train-missing --workers 2
	$(VPY) -m learners.averaging "results/auv_explore/policies/AUV2D-v0/seed 0/cac"
	$(VPY) -m learners.averaging "results/auv_explore/policies/AUV2D-v0/seed 1/cac"
	$(VPY) -m learners.averaging "results/auv_explore/policies/AUV2D-v0/seed 2/cac"
	$(VPY) -m learners.averaging "results/auv_explore/policies/AUV2D-v0/seed 3/cac"
	$(VPY) -m learners.averaging "results/auv_explore/policies/AUV2D-v0/seed 4/cac"
	for s in 0 1 2 3 4; do $(VPY) -m studies.select "results/auv_explore/policies/AUV2D-v0/seed $$s/cac" --with-average --env-options '{"velocity_obs": "both"}' || exit 1; done
	$(VPY) -m studies.ablations --config studies/configs/auv_explore.toml
	$(VPY) -m studies.collisions results/auv_explore
	$(VPY) -m studies.ablations --config studies/configs/auv_noise.toml
	$(VPY) -m studies.ablations --config studies/configs/auv_explore_ema.toml --train-missing --workers 2
	for s in 5 6; do $(VPY) -m learners.averaging "results/auv_explore_ema/policies/AUV2D-v0/seed $$s/cac" || exit 1; done
	for s in 5 6; do $(VPY) -m studies.select "results/auv_explore_ema/policies/AUV2D-v0/seed $$s/cac" --with-average || exit 1; done
	$(VPY) -m studies.ablations --config studies/configs/auv_explore_ema.toml
	$(VPY) -m studies.ablations --config studies/configs/auv_anneal.toml --train-missing --workers 2
	for s in 7 8 9; do $(VPY) -m learners.averaging "results/auv_anneal/policies/AUV2D-v0/seed $$s/cac" || exit 1; done
	$(VPY) -m studies.select "results/auv_anneal/policies/AUV2D-v0/seed 7/cac"
	$(VPY) -m studies.ablations --config studies/configs/auv_anneal.toml
	$(VPY) -m studies.ablations --config studies/configs/auv_fresh.toml
	$(VPY) -m studies.ablations --config studies/configs/auv_fast.toml --train-missing --workers 1
	$(VPY) -m learners.averaging "results/auv_fast/policies/AUV2D-v0/1.2M steps, 2 threads/cac"
	$(VPY) -m studies.ablations --config studies/configs/auv_fast.toml
	$(VPY) -m studies.ablations --config studies/configs/auv_small.toml --train-missing --workers 2
	for s in 10 11 12 13 15 16 17 18; do $(VPY) -m learners.averaging "results/auv_small/policies/AUV2D-v0/seed $$s/cac" || exit 1; done
	$(VPY) -m studies.ablations --config studies/configs/auv_small.toml
	$(VPY) -m studies.collisions results/auv_small
	$(VPY) -m studies.ablations --config studies/configs/auv_small_fast.toml --train-missing --workers 1
	$(VPY) -m studies.seeds results/auv_anneal results/auv_small --success-target 0.9 --collision-target 0.05 --out results/auv_anneal_runs
	$(VPY) -m studies.ablations --config studies/configs/auv_ship_select.toml --workers 2
	$(VPY) -m studies.ablations --config studies/configs/auv_ship_select2.toml --workers 2
	$(VPY) -m studies.ablations --config studies/configs/auv_fresh_default.toml --workers 2
	for s in 10 11 12 13 15 16 17 18; do $(VPY) -m learners.averaging "results/auv_small/policies/AUV2D-v0/seed $$s/cac" --committee || exit 1; done
	$(VPY) -m studies.ablations --config studies/configs/auv_committee.toml --workers 2
	$(VPY) -m studies.ablations --config studies/configs/auv_methods.toml --train-missing --workers 2
	$(VPY) -m studies.ablations --config studies/configs/auv_rerun.toml --train-missing --workers 1
	$(VPY) -m studies.ablations --config studies/configs/auv_long_s2.toml --train-missing --workers 1
	$(VPY) -m studies.collisions results/auv_long_s2
	$(VPY) -m studies.ablations --config studies/configs/auv_tail_guard.toml --train-missing --workers 2
	$(VPY) -m studies.collisions results/auv_tail_guard
	$(VPY) -m studies.seeds results/auv_small results/auv_tail_guard --success-target 0.9 --collision-target 0.05 --min-train-success 0.75 --out results/auv_tail_guard_runs
	$(VPY) -m studies.ablations --config studies/configs/auv_anneal_gate.toml --train-missing --workers 2
	$(VPY) -m studies.ablations --config studies/configs/auv_collision_guard.toml --train-missing --workers 2
	$(VPY) -m studies.ablations --config studies/configs/auv_cert_recent.toml --train-missing --workers 2
	$(VPY) -m studies.ablations --config studies/configs/auv_recovery_stage1.toml --train-missing --workers 2
	$(VPY) -m studies.ablations --config studies/configs/auv_gamma.toml --train-missing --workers 2
	$(VPY) -m studies.seeds results/auv_gamma --success-target 0.9 --collision-target 0.05 --out results/auv_gamma_runs
	$(VPY) -m studies.collisions results/auv_gamma
	$(VPY) -m studies.ablations --config studies/configs/auv_gamma_cert.toml --workers 2
	$(VPY) -m studies.paired results/auv_gamma_cert --base cac --other cac+cert
	$(VPY) -m studies.ablations --config studies/configs/auv_gamma_stage1.toml --train-missing --workers 2
	$(VPY) -m studies.seeds results/auv_gamma_stage1 --success-target 0.9 --collision-target 0.05 --out results/auv_gamma_stage1_runs
	$(VPY) -m studies.ablations --config studies/configs/auv_gamma_stage1_long.toml --train-missing --workers 2
	$(VPY) -m studies.seeds results/auv_gamma_stage1_long --success-target 0.9 --collision-target 0.05 --out results/auv_gamma_stage1_long_runs
	$(VPY) -m studies.collisions results/auv_gamma_stage1_long
	$(VPY) -m studies.ablations --config studies/configs/auv_gamma_fresh.toml --train-missing --workers 2
	$(VPY) -m studies.seeds results/auv_gamma_fresh --success-target 0.9 --collision-target 0.05 --out results/auv_gamma_fresh_runs
	$(VPY) -m studies.seeds results/auv_gamma_stage1_long results/auv_gamma_fresh --success-target 0.9 --collision-target 0.05 --out results/auv_gamma_long_all_runs
	$(VPY) -m studies.collisions results/auv_gamma_fresh
	$(VPY) -m studies.ablations --config studies/configs/auv_gamma_long_cert.toml --workers 2
	$(VPY) -m studies.paired results/auv_gamma_long_cert --base cac --other cac+cert
	$(VPY) -m studies.ablations --config studies/configs/auv_gamma_long_solo.toml --train-missing --workers 1
	$(VPY) -m studies.ablations --config studies/configs/auv_gamma_fast.toml --train-missing --workers 1
	$(VPY) -m studies.ablations --config studies/configs/auv_gamma_solo_epyc.toml --train-missing --workers 1
	$(VPY) -m studies.ablations --config studies/configs/auv_gamma_epyc.toml --train-missing --workers 2
	$(VPY) -m studies.seeds results/auv_gamma_epyc --success-target 0.9 --collision-target 0.05 --out results/auv_gamma_epyc_runs
	$(VPY) -m studies.ablations --config studies/configs/auv_gamma_solo_epyc2.toml --train-missing --workers 1
	$(VPY) -m studies.seeds results/auv_gamma_solo_epyc2 --variant '^seed \d+, alone, 2 update threads$$' --success-target 0.9 --collision-target 0.05 --out results/auv_gamma_solo_epyc2_runs
	$(VPY) -m studies.collisions results/auv_gamma_solo_epyc2
	$(VPY) -m studies.ablations --config studies/configs/auv_gamma_solo_epyc3.toml --train-missing --workers 1
	$(VPY) -m studies.ablations --config studies/configs/auv_gamma_noguard.toml --train-missing --workers 2
	$(VPY) -m studies.collisions results/auv_gamma_noguard
	$(VPY) -m studies.ablations --config studies/configs/auv_gamma_prospect_solo.toml --train-missing --workers 1
	$(VPY) -m studies.collisions results/auv_gamma_prospect_solo
	$(VPY) -m studies.ablations --config studies/configs/auv_gamma_prospect.toml --train-missing --workers 2
	$(VPY) -m studies.collisions results/auv_gamma_prospect
	$(VPY) -m studies.seeds results/auv_gamma_stage1_long results/auv_gamma_fresh results/auv_gamma_solo_epyc results/auv_gamma_epyc results/auv_gamma_solo_epyc2 results/auv_gamma_solo_epyc3 results/auv_gamma_prospect_solo results/auv_gamma_prospect --variant '^seed \d+(, alone, 2 update threads)?$$' --success-target 0.9 --collision-target 0.05 --out results/auv_gamma_all_hosts_runs
	$(VPY) -m studies.ablations --config studies/configs/auv_gamma_solo_fast.toml --train-missing --workers 1
	$(VPY) -m studies.ablations --config studies/configs/auv_gamma_pair_fresh.toml --train-missing --workers 2
	$(VPY) -m studies.seeds results/auv_gamma_solo_fast results/auv_gamma_pair_fresh --variant '^seed \d+(, alone)?$$' --success-target 0.9 --collision-target 0.05 --out results/auv_gamma_seeds_52_55_runs
	$(VPY) -m studies.ablations --config studies/configs/auv_gamma_p2_test.toml --train-missing --workers 2
	$(VPY) -m studies.collisions results/auv_gamma_p2_test
	$(VPY) -m studies.seeds results/auv_gamma_solo_fast results/auv_gamma_pair_fresh results/auv_gamma_p2_test --variant '^seed \d+(, alone)?$$' --success-target 0.9 --collision-target 0.05 --out results/auv_gamma_seeds_51_56_runs
	$(VPY) -m studies.seeds results/auv_gamma_stage1_long results/auv_gamma_fresh results/auv_gamma_solo_epyc results/auv_gamma_epyc results/auv_gamma_solo_epyc2 results/auv_gamma_solo_epyc3 results/auv_gamma_prospect_solo results/auv_gamma_prospect results/auv_gamma_solo_fast results/auv_gamma_pair_fresh results/auv_gamma_p2_test --variant '^seed \d+(, alone, 2 update threads|, alone)?$$' --success-target 0.9 --collision-target 0.05 --out results/auv_gamma_all_24_runs
	$(VPY) -m studies.ablations --config studies/configs/auv_gamma_unrestricted_seeds.toml --train-missing --workers 2
	$(VPY) -m studies.collisions results/auv_gamma_unrestricted_seeds
	$(VPY) -m studies.ablations --config studies/configs/auv_gamma_goal_only_seeds.toml --train-missing --workers 2
	$(VPY) -m studies.ablations --config studies/configs/auv_gamma_forward.toml --train-missing --workers 2
	$(VPY) -m studies.collisions results/auv_gamma_forward
	$(VPY) -m studies.seeds results/auv_gamma_forward --variant '^seed \d+$$' --success-target 0.9 --collision-target 0.05 --out results/auv_gamma_forward_runs
	$(VPY) -m studies.ablations --config studies/configs/auv_gamma_forward_more.toml --train-missing --workers 2
	$(VPY) -m studies.collisions results/auv_gamma_forward_more
	$(VPY) -m studies.seeds results/auv_gamma_forward results/auv_gamma_forward_more --variant '^seed \d+$$' --success-target 0.9 --collision-target 0.05 --out results/auv_gamma_forward_10_runs
	$(VPY) -m studies.ablations --config studies/configs/auv_gamma_forward_solo.toml --train-missing --workers 1
	$(VPY) -m studies.collisions results/auv_gamma_forward_solo
	$(VPY) -m studies.seeds results/auv_gamma_forward results/auv_gamma_forward_more results/auv_gamma_forward_solo --variant '^seed \d+(, alone)?$$' --success-target 0.9 --collision-target 0.05 --out results/auv_gamma_forward_all_runs
	$(VPY) -m studies.ablations --config studies/configs/auv_gamma_forward_seeds72.toml --train-missing --workers 2
	$(VPY) -m studies.collisions results/auv_gamma_forward_seeds72
	$(VPY) -m studies.seeds results/auv_gamma_forward results/auv_gamma_forward_more results/auv_gamma_forward_solo results/auv_gamma_forward_seeds72 --variant '^seed \d+(, alone)?$$' --success-target 0.9 --collision-target 0.05 --out results/auv_gamma_forward_57_on
	$(VPY) -m studies.ablations --config studies/configs/auv_recovery_entropy.toml --train-missing --workers 1 --variant 'seed 84, alone' --variant 'seed 89, alone' --variant 'seed 96, alone'
	$(VPY) -m studies.ablations --config studies/configs/auv_recovery_entropy.toml --train-missing --workers 2
	$(VPY) -m studies.seeds results/auv_recovery_entropy --variant '^seed (7[89]|[89]\d|1\d\d), (j1_entropy|alone)$$' --success-target 0.9 --collision-target 0.05 --out results/auv_recovery_entropy_runs
	$(VPY) -m studies.collisions results/auv_recovery_entropy
	$(VPY) -m studies.ablations --config studies/configs/auv_gamma_forward_unrestricted.toml --train-missing --workers 2
	$(VPY) -m studies.collisions results/auv_gamma_forward_unrestricted
	$(VPY) -m studies.ablations --config studies/configs/auv_gamma_forward_baselines.toml --train-missing --workers 2
	$(VPY) -m studies.collisions results/auv_gamma_forward_baselines
	for m in goal_only balanced; do $(VPY) -m studies.paired results/auv_gamma_forward results/auv_gamma_forward_baselines --base cac --other $$m --variant '^seed 5[78]$$' --out results/auv_gamma_forward_baselines/paired_cac_vs_$$m; done
	$(VPY) -m studies.paired results/auv_gamma_forward results/auv_gamma_forward_unrestricted --base cac --other unrestricted --variant '^seed 5[78]$$' --out results/auv_gamma_forward_unrestricted/paired_cac_vs_unrestricted
	$(VPY) -m studies.ablations --config studies/configs/auv_gamma_forward_balanced_more.toml --train-missing --workers 2
	$(VPY) -m studies.collisions results/auv_gamma_forward_balanced_more
	$(VPY) -m studies.paired results/auv_gamma_forward results/auv_gamma_forward_baselines results/auv_gamma_forward_balanced_more --base cac --other balanced --variant '^seed (57|58|59|60)$$' --out results/auv_gamma_forward_balanced_more/paired_cac_vs_balanced
	$(VPY) -m studies.ablations --config studies/configs/auv_gamma_stage1_gate.toml --train-missing --workers 1
	$(VPY) -m studies.collisions results/auv_gamma_stage1_gate
	$(VPY) -m studies.ablations --config studies/configs/auv_gamma_s2_warmup.toml --train-missing --workers 1
	$(VPY) -m studies.collisions results/auv_gamma_s2_warmup
	$(VPY) -m studies.collisions results/auv_anneal_gate
	$(VPY) -m studies.ablations --config studies/configs/auv_cert_tune.toml --workers 2
	$(VPY) -m studies.ablations --config studies/configs/auv_cert.toml --workers 2
	$(VPY) -m studies.paired results/auv_cert --base cac --other cac+cert
	$(VPY) -m studies.collisions results/auv_cert
	$(VPY) -m studies.ablations --config studies/configs/auv_cert_more.toml --workers 2
	$(VPY) -m studies.paired results/auv_cert_more --base cac --other cac+cert
	$(VPY) -m studies.collisions results/auv_cert_more
	$(VPY) -m studies.ablations --config studies/configs/auv_cert_shift.toml --workers 2
	$(VPY) -m studies.paired results/auv_cert_shift --base cac --other cac+cert
	$(VPY) -m studies.ablations --config studies/configs/cert_risky_starts.toml --workers 2
	$(VPY) -m studies.paired results/cert_risky_starts --base cac --other cac+cert
	$(VPY) -m studies.collisions results/cert_risky_starts
	$(VPY) -m studies.ablations --config studies/configs/cert_baselines.toml --workers 2
	for m in goal_only balanced unrestricted; do $(VPY) -m studies.paired results/cert_baselines --base $$m --other $$m+cert; done
	$(VPY) -m studies.ablations --config studies/configs/cert_baselines_cartpole.toml --workers 2
	$(VPY) -m studies.ablations --config studies/configs/cert_margin_tune.toml --workers 2
	$(VPY) -m studies.cartpole
	$(VPY) -m studies.calibration
	$(VPY) -m studies.ablations --config studies/configs/nav_starts.toml --train-missing --workers 2
	$(VPY) -m studies.calibration --config studies/configs/calibration_explore.toml
	$(VPY) -m studies.calibration --config studies/configs/calibration_gamma.toml
	$(VPY) -m studies.calibration --config studies/configs/calibration_gamma_long.toml
	$(VPY) -m studies.calibration --config studies/configs/calibration_gamma_fresh.toml
	$(VPY) -m studies.calibration --config studies/configs/calibration_gamma997_methods.toml
	$(VPY) -m studies.calibration --config studies/configs/calibration_gamma_forward.toml --workers 2
	$(VPY) -m studies.calibration --config studies/configs/calibration_forward_entropy.toml --workers 2
	$(VPY) -m studies.calibration --config studies/configs/calibration_nav_gaps.toml
	$(VPY) -m studies.calibration --config studies/configs/calibration_nav_dense.toml --workers 1
	$(MAKE) critic-swap actor-swap rng-swap replay-swap stage2-demos

# The safety-critic swap of studies/configs/auv_critic_swap.toml: two seeds' Stage 1
# paused at its end, four cells grafted (learners.graft) and resumed, then evaluated.
SWAP := results/auv_critic_swap
comma := ,
SWAP_FLAGS := --env safenav/AUV2D-v0 \
    --env-kwargs '{"velocity_obs":"both","approach_start":[0.2,2.0],"approach_prob":0.5,"start_speed":1.0}' \
    --eval-env-kwargs '{"velocity_obs":"both"}' --steps 2000000 --stage1-fraction 0.3 \
    --num-envs 32 --gamma 0.997 --tau 0.02 --actor-hidden 128,128 --critic-hidden 128,128,128 \
    --stage2-lr-final 0.0 --policy-snapshot-every 50000 --no-progress
swap-stage1: $(STAMP)
	for s in 41 42; do test -f $(SWAP)/stage1/seed$$s/replay.npz || \
	    $(VPY) -m learners.train $(SWAP_FLAGS) --seed $$s --out $(SWAP)/stage1/seed$$s --stop-at 600000; done
critic-swap: swap-stage1
	for cell in 41_41 41_42 42_42 42_41; do a=$${cell%_*}; c=$${cell#*_}; \
	    test -d $(SWAP)/cells/a$${a}_c$$c || $(VPY) -m learners.graft --base $(SWAP)/stage1/seed$$a \
	        --donor $(SWAP)/stage1/seed$$c --out $(SWAP)/cells/a$${a}_c$$c; \
	    test -f $(SWAP)/cells/a$${a}_c$$c/summary.json && ! test -f $(SWAP)/cells/a$${a}_c$$c/replay.npz || \
	        $(VPY) -m learners.train $(SWAP_FLAGS) --seed $$a --out $(SWAP)/cells/a$${a}_c$$c --resume; done
	$(VPY) -m studies.ablations --config studies/configs/auv_critic_swap.toml --workers 2
	$(VPY) -m studies.collisions $(SWAP)
	$(VPY) -m learners.reproduce --blocks $(SWAP)/cells/* --block-size 100000 --max-block 14 \
	    --columns collision_rate,success_rate
	$(VPY) -m learners.reproduce --replay $(SWAP)/stage1/seed41 $(SWAP)/stage1/seed42 \
	    --replay-last 150000

# $(call short_swap,STUDY,LETTER,PARTS): studies/configs/STUDY.toml's two cells, the paused
# seeds 41 and 42 each with the other's PARTS (learners.graft), resumed to 900k.
define short_swap
	for cell in 41_42 42_41; do a=$${cell%_*}; o=$${cell#*_}; d=results/$(1)/cells/a$${a}_$(2)$$o; \
	    test -d $$d || $(VPY) -m learners.graft --part $(3) --base $(SWAP)/stage1/seed$$a \
	        --donor $(SWAP)/stage1/seed$$o --out $$d; \
	    test -f $$d/summary.json || \
	        $(VPY) -m learners.train $(SWAP_FLAGS) --seed $$a --out $$d --resume --stop-at 900000; done
	$(VPY) -m learners.reproduce --blocks results/$(1)/cells/* --block-size 100000 \
	    --max-block 3 --columns collision_rate,success_rate
	$(VPY) -m studies.ablations --config studies/configs/$(1).toml --workers 2
endef

# studies/configs/auv_actor_swap.toml: each other's actor.
actor-swap: swap-stage1
	$(call short_swap,auv_actor_swap,p,actor)

# studies/configs/auv_rng_swap.toml: each other's task critic and random streams.
rng-swap: swap-stage1
	$(call short_swap,auv_rng_swap,r,task_critic$(comma)rng)

# studies/configs/auv_replay_swap.toml: everything but the replay data (and episode seeds).
replay-swap: swap-stage1
	$(call short_swap,auv_replay_swap,n,actor$(comma)safety_critic$(comma)task_critic$(comma)rng)

# studies/configs/auv_stage2_demos.toml: seeds 41 and 42 resumed from Stage 2's start with
# 100 cbf_qp episodes in the replay (TrainConfig.stage2_demos), to 2.0M; seed 43 with the
# demos from scratch; then the 1.2M snapshots of those runs on validation scenes
# (auv_stage2_demos_budget.toml), the filter from the exploring starts
# (auv_filter_exploring_starts.toml) and the fresh seeds 48-51 (auv_stage2_demos_fresh.toml).
DEMOS := results/auv_stage2_demos/cells
stage2-demos: swap-stage1
	for s in 41 42; do d=$(DEMOS)/a$${s}_d100; \
	    test -d $$d || $(VPY) -m learners.graft --base $(SWAP)/stage1/seed$$s \
	        --donor $(SWAP)/stage1/seed$$s --out $$d; \
	    test -f $$d/summary.json || $(VPY) -m learners.train \
	        $(SWAP_FLAGS) --stage2-demos 100 --seed $$s --out $$d --resume; done
	test -f $(DEMOS)/a43_d100/summary.json || $(VPY) -m learners.train $(SWAP_FLAGS) \
	    --stage2-demos 100 --seed 43 --out $(DEMOS)/a43_d100
	$(VPY) -m learners.reproduce --blocks $(DEMOS)/* --block-size 100000 --max-block 14 \
	    --columns collision_rate,success_rate
	$(VPY) -m studies.ablations --config studies/configs/auv_stage2_demos.toml --workers 2
	$(VPY) -m studies.ablations --config studies/configs/auv_stage2_demos_budget.toml --workers 2
	$(VPY) -m studies.ablations --config studies/configs/auv_filter_exploring_starts.toml --workers 2
	$(VPY) -m studies.ablations --config studies/configs/auv_stage2_demos_fresh.toml \
	    --train-missing --workers 2
	$(VPY) -m studies.ablations --config studies/configs/auv_stage2_demos_unrestricted.toml \
	    --train-missing --workers 2

clean-venv:
	rm -rf $(VENV)
