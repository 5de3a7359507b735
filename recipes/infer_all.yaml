name: infer_all
description: The Infer-all baseline (whole plan from the first observation, no replanning), paper settings.
generate:
  episodes_per_task: 300
  tasks: all
  workers: 2
  seed_start: 0
train_coarse:
  args:
    policy.preset: paper  # frozen T5-base and CLIP from the Hub, soft prompts (lr 5e-5)
    policy.num_epochs: 10
    policy.plan_mode: infer_all
    batch_size: 8
train_fine:
  bc_args:
    policy.preset: paper  # the paper's conv network over the depth image, which PPO fine-tunes
    batch_size: 64
    steps: 20000
  ppo_args:
    envs: 32
    total-steps: 1000000
    lr: 0.0001
push:
  coarse_repo_id: lab/erra-coarse-infer-all
  fine_repo_id: lab/erra-fine-infer-all
evaluate:
  agent: infer_all
  trials_per_task: 500
  workers: 2
  extra:
    - {name: slip, perturbation: slip, slip-p: 0.2}
targets: {}
