"""What the learners read besides their own collection: demonstrations and sequence sampling.

``demos`` records, loads and finds expert demonstrations (Crafter's scripted experts);
``sequences`` holds ``SequenceSampler``, the world model's contiguous chunks of replay;
``goal_pools`` draws RIG's exploration goals from replay, uniformly or skewed (Skew-Fit).
Nothing here imports a training loop.
"""
