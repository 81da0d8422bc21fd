# Written by cotransport calibrate (studies/calibrate.py): the population it started from, with
# the fitted hyper-parameters; calibration: says to what, on which seeds, and what it reached.
# `cotransport calibrate --population paper --setup paper --seeds 1000 --rungs 20,40 --evaluations 8
# --predict-seeds 9701,9702 --workers 2` on dca960d (with the follower's share and the planner's
# margin fixes), then renamed from paper_calibrated (the old loop's file keeps that name).
name: paper_bench_calibrated
description: 'The people of the paper population, with the median of ttc_react_s, the median of max_push_N,
  the median of fatigue_time_constant_s fitted by cotransport calibrate to the paper''s literal mpc_only
  column on the paper scenes (see calibration: below).'
model: impedance
parameters:
  human.model.leadership:
    distribution: beta
    a: 1.0
    b: 2.0
    range: [0.0, 1.0]
    choice: 'The paper''s people both follow (Fig. 3) and lead (Fig. 4); how often people lead a carried
      object is not measured in it. A beta(1, 2): mostly followers, mean 1/3.'
  human.model.follower_share:
    distribution: uniform
    low: 0.25
    high: 0.45
    range: [0.0, 0.5]
    source: 'The paper''s Assumption 1: a complying person supplies the share p of the plan''s input,
      p = 0.5 "estimated from collected trial data where the human limits to playing a complying role"
      (Table I). Here it is the share of what the motion it perceives needs on the load it feels; the
      top of the range is p and the small-gain bound 1 / (1 + K1) of a follower beside a robot that follows
      it (docs/human.md); the spread below it is a choice.'
  human.model.reaction_delay_s:
    distribution: uniform
    low: 0.15
    high: 0.32
    range: [0.07, 0.32]
    source: Triggered reactions 70-320 ms after a perturbation (Crago, Houk & Hasan 1976); visual feedback
      about 200 ms.
  human.model.plan_speed_m_per_s:
    distribution: uniform
    low: 0.05
    high: 0.12
    range: [0.03, 0.25]
    source: 'The paper''s pace: Table I''s v_thr (5 cm/s) is the approach its safe stop acts on, and Fig.
      4''s object approaches the wall over d_thr (15 cm) in about 3 s (8.8-11.9 s); T is 100 s. The spread
      is a choice.'
  human.model.stiffness_N_per_m:
    distribution: lognormal
    median: 300.0
    sigma: 0.35
    range: [100.0, 1000.0]
    source: Hand endpoint stiffness measured by perturbation, of the order of 100-1000 N/m from relaxed
      posture to co-contraction (Mussa-Ivaldi, Hogan & Bizzi 1985; Shadmehr & Mussa-Ivaldi 1993; Burdet
      et al. 2001).
  human.model.stiffness_per_force_per_m:
    distribution: uniform
    low: 5.0
    high: 20.0
    range: [0.0, 30.0]
    source: Endpoint stiffness grows about linearly with the force a person exerts (Tee, Burdet, Chew
      & Milner 2004; Takagi et al. 2020); 5-20 N/m per N (+250 to +1000 N/m at 50 N) keeps it within the
      measured range.
  human.model.damping_Ns_per_m:
    distribution: lognormal
    median: 40.0
    sigma: 0.3
    range: [15.0, 80.0]
    choice: A damping ratio of about 0.2-0.8 for the stiffness range with the object under the robot's
      admittance; no measured co-manipulation figure is used.
  human.model.ttc_react_s:
    distribution: lognormal
    median: 2.4691424506821162
    sigma: 0.4
    range: [0.5, 5.0]
    choice: 'The time to contact with an obstacle it sees at which a person starts to resist a partner
      driving the object toward it (tau-based action: Lee 1976); no figure for a carried object is known
      to us.'
  human.model.max_push_N:
    distribution: lognormal
    median: 110.06907307899006
    sigma: 0.3
    range: [20.0, 121.0]
    source: The paper's people pushed 54-63 N at their peak on average (Table II); U^h, 70 N per axis,
      bounds a push at 121 N.
  human.model.sustained_fraction:
    distribution: uniform
    low: 0.45
    high: 0.65
    range: [0.3, 0.8]
    source: Sustained over initial push force, about 107/196 = 0.55 two-handed (Snook & Ciriello 1991);
      the spread a choice.
  human.model.fatigue_time_constant_s:
    distribution: lognormal
    median: 19.309592449519556
    sigma: 0.4
    range: [1.0, 20.0]
    choice: How fast a push held against a partner tires toward the sustained force; Snook & Ciriello's
      sustained force is held for seconds after the initial one. No measured time constant is used.
  human.model.effort_time_constant_s:
    distribution: uniform
    low: 0.5
    high: 2.0
    range: [0.3, 3.0]
    choice: How long a push persists before a person pushes harder; an order above the 70-320 ms of triggered
      reactions.
  human.model.effort_rate_N_per_s:
    distribution: uniform
    low: 80.0
    high: 250.0
    range: [30.0, 500.0]
    choice: 'How fast its push can rise, N/s: a voluntary force rising over a few tenths of a second to
      tens of newtons.'
  human.model.yield_after_s:
    distribution: lognormal
    median: 2.7
    sigma: 0.4
    range: [0.5, 8.0]
    source: 'The paper''s Fig. 4: the person pushed against the safe stop for 2.7 s (8.5-11.2 s) before
      its intent changed; the spread is a choice.'
  human.model.initiative_after_s:
    distribution: uniform
    low: 1.0
    high: 4.0
    range: [0.5, 8.0]
    choice: How long a follower waits beside a pair that does not move before it takes the lead; dyads
      negotiate the lead through force (Reed & Peshkin 2008; Mörtl et al. 2012), no figure for the wait
      is known to us.
  human.model.force_noise_N:
    distribution: lognormal
    median: 0.1
    sigma: 0.5
    range: [0.02, 0.5]
    choice: Tremor and drift of a held force, of the order of 0.1 N.
calibration:
  fitted_to: {configuration: mpc_only, collision_free_rate: 0.51, peak_human_force_N_mean: 63.276, intervening_force_s_mean: 5.934}
  scenes: paper
  calibration_seeds: [1000]
  trials_per_seed: 40
  setup:
  - [human.model, impedance]
  - - robot.arm.admittance
    - {}
  - [simulation.duration_s, 100.0]
  - [simulation.stall_timeout_s, 20.0]
  from_population: paper.yaml
  fitted: {'human.model.ttc_react_s:median': 2.4691424506821162, 'human.model.max_push_N:median': 110.06907307899006,
    'human.model.fatigue_time_constant_s:median': 19.309592449519556}
  outside_source_range: []
  at_search_edge: []
  achieved:
    '1000': {collision_free_rate: 0.625, peak_human_force_N_mean: 61.08338985013317, intervening_force_s_mean: 5.1075}
