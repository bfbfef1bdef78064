name: long-runs
algos:
- mappo
- qmix
rewards:
- cr
- dr
- gr
penetrations:
- 0.5
seeds:
- 0
episodes: 20000
sets: []
eval_trials: 3
eval_episodes: 100
n_envs: 1
profile: paper
