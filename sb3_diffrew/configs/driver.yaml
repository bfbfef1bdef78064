# The README's main job: IPPO + DR at 50 % penetration, trained to drive as SUMO's driver
# does (success, lane changes, no collisions). The `paper` profile with SUMO's safe speed (the
# authors' code's setting) and four options beyond the paper; docs/learning.md measures what
# each one changes, on several seeds. Flags and --set override this file:
#   python train.py --config configs/driver.yaml --seed 1
algo: ippo
reward: dr
profile: paper
episodes: 5000
# A decision every 0.5 s: the lateral choice is taken 2 times a second, not 10, so the
# greedy policy commits to a lane change (gamma stays 0.98 per 0.1 s simulation step).
decision_interval: 5
env:
  # SUMO caps each CAV's speed at what lets it stop behind its leader.
  cav_speed_mode: 25
  # No lane change while the CAV's rear is within 6 m of the road's start, where SUMO
  # inserts vehicles during the step, unseen by the gap mask.
  lane_change_entry_guard: 6.0
  # Of two CAVs changing into one lane from both sides at once, side by side, the rear one
  # holds (each gap mask sees the other still two lanes away).
  lane_change_yield: true
hyperparams:
  # The same entropy bonus per second of driving as 0.01 at every 0.1 s step, lowered
  # linearly to 0 over the run so the greedy policy is sure where it matters.
  ent_coef: 0.05
  ent_coef_decay_episodes: 5000
