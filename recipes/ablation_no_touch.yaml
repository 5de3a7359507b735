name: ablation_no_touch
description: ERRA w/o touch (tactile removed from both policies), otherwise the paper recipe.
generate:
  episodes_per_task: 300
  tasks: all
  workers: 2
  seed_start: 0
train_coarse:
  args:
    policy.preset: paper  # frozen T5-base and CLIP from the Hub, soft prompts (lr 5e-5)
    policy.num_epochs: 10
    policy.use_tactile: false
    batch_size: 8
train_fine:
  bc_args:
    policy.preset: paper  # the paper's conv network over the depth image, which PPO fine-tunes
    batch_size: 64
    steps: 20000
    policy.use_tactile: false
  ppo_args:
    envs: 32
    total-steps: 1000000
    lr: 0.0001
    use-tactile: false
push:
  coarse_repo_id: lab/erra-coarse-no-touch
  fine_repo_id: lab/erra-fine-no-touch
evaluate:
  agent: erra
  trials_per_task: 500
  workers: 2
  extra:
    - {name: slip, perturbation: slip, slip-p: 0.2}
targets: {}
