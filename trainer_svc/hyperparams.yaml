# PPO hyperparameters per policy, in the manner of rl-baselines3-zoo.  `rl-paper` is the
# paper's Table 3; its rollout of 2048 steps is split over n_envs environments (n_steps is per env).
rl-paper:
  n_envs: 8
  n_steps: 256
  learning_rate: {schedule: cosine, initial: 5.5e-5, final: 2.97e-8}
  batch_size: 256
  gamma: 0.89
  gae_lambda: 0.95
  clip_range: 0.66
  ent_coef: 0.0
  vf_coef: 0.5
  n_epochs: 10
  network: paper-attention
  # Returns are normalised for the value function (Eq. 4 rewards reach 100 a step); observations are not,
  # so a policy needs nothing but its weights at inference.
  normalize_reward: true
  # The paper's training sources: sidereal targets and slow random walks, starting near the source.
  env: {kind_weights: [0.5, 0.5, 0.0, 0.0], sigma_v_range: [0.002, 0.01], start_offset_deg: 0.2, episode_steps: 128}

# Ours: the fit tracker's prediction is an input and the action corrects it (residual) and picks a
# scan radius in 0.3-1.5 deg; the reward is the signal the step's dwells collect, 100 x their mean true
# beam gain, less 3000 x the aim's error (deg), which keeps the error bounded (trainer_svc/env.py).
rl:
  n_envs: 8
  n_steps: 256
  learning_rate: 3.0e-4
  batch_size: 256
  gamma: 0.9
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  n_epochs: 10
  network: mlp-64
  normalize_reward: true
  env: {mode: assisted, reward: signal, error_penalty: 3000.0, radius_range_deg: [0.3, 1.5],
        kind_weights: [0.45, 0.45, 0.1, 0.0], sigma_v_range: [0.002, 0.02], start_offset_deg: 0.2, episode_steps: 128}
