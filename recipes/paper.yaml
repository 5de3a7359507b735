name: paper
description: The paper's settings (Tab. 2). Needs the Hub for the T5 and CLIP weights; GPU advised.
generate:
  episodes_per_task: 300
  tasks: all
  workers: 2
  seed_start: 0
train_coarse:
  args:
    policy.preset: paper  # frozen T5-base and CLIP from the Hub, soft prompts (lr 5e-5)
    policy.num_epochs: 10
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
  coarse_repo_id: lab/erra-coarse-paper
  fine_repo_id: lab/erra-fine-paper
evaluate:
  agent: erra
  trials_per_task: 500
  workers: 2
  extra:
    - {name: slip, perturbation: slip, slip-p: 0.2}
    - {name: unseen_verb, split: unseen_verb}
    - {name: unseen_noun, split: unseen_noun}
    - {name: unseen_verb_noun, split: unseen_verb_noun}
targets:
  plan_success: 0.95
  task_success: 0.9
