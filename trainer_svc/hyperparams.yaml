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

# Ours: `rl` schedules the conscan tracker's measurements (trainer_svc/schedule_env.py): the tracker
# estimates; the action scales its scan radius (by up to 2x either way) and its cost of not scanning
# (by up to 10x), an action of zero being conscan itself.  The reward is the signal the step's dwells
# collect, 100 x their mean true beam gain, less a penalty on the mean error of its dwells on the
# estimate, counted up to 0.5 deg: 1500 / deg where the tracker was given the target's rate (an
# ephemeris), 800 / deg where it was not (a random walk: signal before position).  With 3000 / deg
# everywhere it scanned wide and kept 0.79-0.85 of the signal on M33; with 1000 / deg its MAE there
# reached 0.0137 deg; 1500 everywhere left the random walks at 0.77 (seed 1-3, in process).
# Trained over sidereal and fixed sources whose ephemeris is off by up to 0.5 deg (drifting), random
# walks and drifts with no ephemeris, and peak SNRs of 6-35 dB; 30 % of the episodes in servo timing
# (trained on the paper's alone, the random walk under servo timing kept 0.76-0.79 of the signal, and
# 0.90 with these); every dish with its own pointing model, each of the seven terms up to 0.2 deg (the
# tracker sees it as an offset that changes across the sky: trained with or without it, the models
# scored alike within the spread between training seeds, on the pointing-model scenario too).
rl:
  n_envs: 32
  n_steps: 256
  learning_rate: 3.0e-4
  batch_size: 512
  gamma: 0.95
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  n_epochs: 10
  network: mlp-64
  log_std_init: -1.0
  normalize_reward: true
  env: {mode: scheduled, reward: signal, error_penalty: 1500.0, error_penalty_free: 800.0, error_cap_deg: 0.5,
        peak_snr_db_range: [6.0, 35.0],
        eph_offset_deg: 0.5, eph_drift_deg_s: 2.0e-5, kind_weights: [0.45, 0.35, 0.1, 0.1],
        sigma_v_range: [0.002, 0.02], start_offset_deg: 0.2, episode_steps: 256, servo_fraction: 0.3,
        pointing_terms_deg: 0.2}

# The previous `rl` (models/rl-fit; run it with --policy rl --model models/rl-fit): the fit tracker's
# prediction is an input and the action corrects it (residual) and picks a scan radius in 0.3-1.5 deg;
# the reward is the signal the step's dwells collect, 100 x their mean true beam gain, less 3000 x the
# aim's error (deg) (trainer_svc/env.py).
rl-fit:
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
