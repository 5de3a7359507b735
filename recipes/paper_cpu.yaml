# The paper's Tab. 2 / Tab. 3 on two CPU cores: the paper's data size and protocol, models that train here.
# A suite: its members are recipes that share one generation (outputs/paper_cpu/data), one training pool and
# one report (outputs/paper_cpu/report/report.md: our rows beside the paper's). `erra-run recipes/paper_cpu.yaml`
name: paper_cpu
description: >-
  The paper's tables on 2 CPU cores: 300 episodes per task, the frozen MiniLM planner (soft prompts) with its
  w/o-touch and Infer-all twins, the BC motor policy and its w/o-touch twin, every row of Tab. 2 and
  Tab. 3 plus slip and human-added object, on test seeds.
generate:
  episodes_per_task: 300
  tasks: all
  workers: 2
  seed_start: 0
parallel_jobs: 2  # trainings at once, one process per core
budget_s: 7200  # the whole run on a quiet 2-core machine; the report prints it as met or MISSED
members:
  erra:
    train_coarse:
      # ErraCoarseConfig's defaults (the shipped MiniLM planner, docs/planner.md); the recipe sets its size
      args: &planner
        policy.device: cpu
        batch_size: 32
        steps: 5000
        save_freq: 1000  # a checkpoint every 1,000 steps: an interrupted training resumes from the last
        log_freq: 200
        num_workers: 1
    train_fine:
      # ErraFineConfig's defaults (the shipped BC motor policy, docs/motor.md); the recipe sets its size. At
      # 300 episodes per task, 6,000 steps met every skill >= 0.96 of the oracle, mean 0.987
      # (docs/results/bench/fine_cell_heads_v3c_300.md). `erra-dagger` still fine-tunes it.
      bc_args: &motor
        policy.device: cpu
        batch_size: 32
        steps: 6000
        save_freq: 1000
        log_freq: 200
        num_workers: 1
    push: {coarse_repo_id: lab/erra-coarse-paper-cpu, fine_repo_id: lab/erra-fine-paper-cpu, datasets: true}
    evaluate:  # 20 trials per task on the seen split and Tab. 3's splits, 10 for every other row
      agent: erra
      trials_per_task: 20
      workers: 2
      extra:
        - {name: unseen_verb, split: unseen_verb, trials-per-task: 20, plan-only: true}  # Tab. 3 reports plans
        - {name: unseen_noun, split: unseen_noun, trials-per-task: 20, plan-only: true}
        - {name: unseen_verb_noun, split: unseen_verb_noun, trials-per-task: 20, plan-only: true}
        - {name: slip, perturbation: slip, slip-p: 0.2, trials-per-task: 10}
        - {name: human_add, perturbation: human_add, trials-per-task: 10}
  no_touch:  # ERRA w/o touch: no tactile input to either policy
    train_coarse:
      args: {<<: *planner, policy.use_tactile: false}
    train_fine:
      bc_args: {<<: *motor, policy.use_tactile: false}
    push: {coarse_repo_id: lab/erra-coarse-paper-cpu-no-touch, fine_repo_id: lab/erra-fine-paper-cpu-no-touch, datasets: false}
    evaluate: {agent: erra, trials_per_task: 10, workers: 2}
  infer_all:  # the whole plan from the first observation, executed without replanning, by ERRA's motor policy
    train_coarse:
      args: {<<: *planner, policy.plan_mode: infer_all}
    train_fine: {reuse: erra}
    push: {coarse_repo_id: lab/erra-coarse-paper-cpu-infer-all, fine_repo_id: lab/erra-fine-paper-cpu-infer-all, datasets: false}
    evaluate:
      agent: infer_all
      trials_per_task: 10
      workers: 2
      extra:
        - {name: slip, perturbation: slip, slip-p: 0.2, trials-per-task: 10}
        - {name: human_add, perturbation: human_add, trials-per-task: 10}
targets:  # the closed loop (learned planner + learned motor policy) and Tab. 3's plans, against the paper's
  erra.plan_success: 0.97
  erra.task_success: 0.92
  erra.unseen_verb.plan_success: 0.76
  erra.unseen_noun.plan_success: 0.78
  erra.unseen_verb_noun.plan_success: 0.62
