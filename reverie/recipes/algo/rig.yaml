# RIG: goal-conditioned TD3 on VAE latents, imagined goals from the prior, relabeled in replay.
defaults:
  - rig_schema
  - _self_

name: rig  # learner family
reward: latent  # latent (RIG), pixel_mse (ablation) or state (oracle)
metric: euclidean  # latent distance: euclidean or mahalanobis
relabel: [0.1, 0.4, 0.5, 0.0]  # goal sources in replay: rollout, future, prior, buffer
train_goals: prior  # exploration goals: prior (RIG's imagined goals) replay (a stored frame's latent, uniform) or skew (Skew-Fit's weights)
goal_skew: -1.0  # skew: the exponent alpha on each stored frame's estimated density (0: uniform)
goal_skew_neighbours: 10  # skew: k of the kNN density estimate in latent space
latent_dim: 4  # VAE latent size
beta: 0.5  # weight of the KL term (2.5 collapsed the posterior on reacher)
vae_depth: 16  # VAE conv width
vae_blur: 0.0  # std (pixels) of a Gaussian blur the VAE sees and reconstructs its images through (0: none)
vae_isometry: 0.0  # weight of a term holding latent distances to blurred-image distances (0: off)
vae_isometry_blur: 8.0  # std (pixels) of that term's blur
vae_batch_size: 64  # images per VAE step
vae_optim: {name: adam, lr: 0.002, eps: 1.0e-08, betas: [0.9, 0.999], weight_decay: 0.0, grad_clip: null}  # the VAE's optimiser
explore_frames: 2000  # frames of the random exploration policy first
vae_pretrain_steps: 1000  # VAE steps on the exploration images (KL warmed up over the first half)
vae_goal_images: 0  # goal images drawn from the env first, half of every VAE batch (rlkit's oracle dataset; 0: off)
vae_every: 2000  # frames between VAE fine-tuning rounds
vae_steps: 50  # VAE steps per fine-tuning round
gamma: 0.99  # discount
reward_scale: 1.0  # factor on the relabelled reward (rlkit's reward_scale)
tau: 0.005  # soft target update rate
batch_size: 128  # transitions per TD3 step
utd: 1.0  # TD3 updates per env step (rlkit uses 4; 0.2 was the pre-cache recipe)
latent_cache: bulk  # latents kept in replay: bulk (re-encode after each VAE round), lazy or off
free_bits: 0.0  # KL floor per latent dimension in nats (0: off)
collapse_threshold: 0.05  # a latent dimension is active if its spread over images exceeds this
collapse_kl: .inf  # ... or if its KL from the prior exceeds this (nats; .inf: spread alone)
collapse_check_every: 100  # VAE steps between collapse checks
collapse_action: reinit  # on collapse (no active dim): reinit (weights + warm-up) or warmup
collapse_beta_decay: 0.1  # factor on beta at each collapse restart (0.5 collapsed again)
policy_delay: 2  # critic steps per actor step
policy_noise: 0.2  # target policy smoothing noise
noise_clip: 0.5  # clip of that noise
explore_sigma: 0.2  # Gaussian exploration noise on actions
hidden: 256  # actor and critic width
actor_optim: {name: adam, lr: 0.001, eps: 1.0e-08, betas: [0.9, 0.999], weight_decay: 0.0, grad_clip: null}  # the actor's optimiser (fused Adam)
critic_optim: {name: adam, lr: 0.001, eps: 1.0e-08, betas: [0.9, 0.999], weight_decay: 0.0, grad_clip: null}  # the critics' optimiser (fused Adam)
success_threshold: 0.05  # true distance counted as reaching the goal
eval_goals: 8  # fixed goal images per evaluation
random_policy: false  # true: act at random and learn nothing (the random baseline)
