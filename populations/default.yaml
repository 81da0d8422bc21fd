# People as the sources describe them, before any fit to the paper
# (cotransport study --population default). Each parameter: its
# distribution, the range its source gives (draws are truncated to it) and
# the source, or, where no measured figure is known to us, why the numbers
# are a modelling choice. docs/human.md describes each parameter. The fit:
# entries are what cotransport calibrate varies, at most one per target of
# Table II's column (three; docs/human.md says which and why).
name: default
description: >-
  People who differ as the sources describe them: in leadership, arm
  impedance, reaction delay, pace, how far ahead they notice what they see,
  how hard they resist and push when they disagree, how long they hold a
  push before changing their mind, and tremor. Not fitted to the paper.
parameters:
  human.model.leadership:
    distribution: beta
    a: 1.0
    b: 2.0
    range: [0.0, 1.0]
    choice: >-
      The paper's people both follow (Fig. 3) and lead (Fig. 4); how often
      people lead a carried object is not measured in it. A beta(1, 2):
      mostly followers, mean 1/3.
  human.model.reaction_delay_s:
    distribution: uniform
    low: 0.15
    high: 0.32
    range: [0.07, 0.32]
    source: >-
      Triggered reactions 70-320 ms after a perturbation (Crago, Houk &
      Hasan 1976); visual feedback about 200 ms. Uniform over 150-320 ms.
  human.model.stiffness_N_per_m:
    distribution: lognormal
    median: 250.0
    sigma: 0.35
    range: [100.0, 1000.0]
    source: >-
      Hand endpoint stiffness measured by perturbation, of the order of
      100-1000 N/m from relaxed posture to co-contraction (Mussa-Ivaldi,
      Hogan & Bizzi 1985; Shadmehr & Mussa-Ivaldi 1993; Burdet et al. 2001).
  human.model.damping_Ns_per_m:
    distribution: lognormal
    median: 40.0
    sigma: 0.3
    range: [15.0, 80.0]
    choice: >-
      A damping ratio of about 0.2-0.8 for the stiffness range with the
      10 kg object (B = 2 zeta sqrt(K M)); no measured co-manipulation
      figure is used.
  human.model.plan_speed_m_per_s:
    distribution: uniform
    low: 0.15
    high: 0.30
    range: [0.10, 0.50]
    choice: >-
      A careful carry; 0.25 m/s is also the robot's limit (ISO 10218-1's
      collaborative speed).
  human.model.obstacle_influence_m:
    distribution: lognormal
    median: 0.20
    sigma: 0.4
    range: [0.05, 0.50]
    choice: >-
      How far ahead of an obstacle it sees a person starts to steer around
      it; no measured figure for a carried object is known to us.
    fit: {median: [0.05, 0.40]}
  human.model.resist_approach_Ns_per_m:
    distribution: lognormal
    median: 100.0
    sigma: 0.5
    range: [20.0, 400.0]
    choice: >-
      How hard it resists the object's approach to an obstacle it sees, N
      per m/s: at 0.25 m/s, 5-100 N, up to the force limit of U^h.
    fit: {median: [20.0, 400.0]}
  human.model.hold_s:
    distribution: lognormal
    median: 2.0
    sigma: 0.5
    range: [0.1, 8.0]
    source: >-
      How long a person insists before changing its way after a haptic
      disagreement: the paper's Fig. 4, 2.7 s against the safe stop; here how
      long it holds the object off an obstacle it sees, expecting its partner
      to turn, before steering around it. The spread is a choice.
  human.model.obstacle_brace_stiffness_N_per_m:
    distribution: lognormal
    median: 1000.0
    sigma: 0.3
    range: [500.0, 1500.0]
    source: >-
      The endpoint stiffness of a co-contracting arm, up to about 1000 N/m
      and more along the unstable direction (Burdet et al. 2001; a model of
      force-dependent impedance: Tee, Burdet, Chew & Milner 2004).
  human.model.max_push_N:
    distribution: lognormal
    median: 50.0
    sigma: 0.3
    range: [20.0, 121.0]
    source: >-
      The paper's people pushed 54-63 N at their peak on average (Table II);
      U^h, 70 N per axis (the 60-80 N per axis of co-manipulation studies),
      bounds a push at 121 N.
    fit: {median: [20.0, 121.0]}
  human.model.effort_time_constant_s:
    distribution: uniform
    low: 0.5
    high: 2.0
    range: [0.3, 3.0]
    choice: >-
      How long a push persists before a person pushes harder; an order above
      the 70-320 ms of triggered reactions.
  human.model.yield_after_s:
    distribution: lognormal
    median: 2.0
    sigma: 0.4
    range: [0.5, 6.0]
    source: >-
      The paper's Fig. 4: the person pushed against the safe stop for 2.7 s
      (8.5-11.2 s) before its intent changed; the spread is a choice.
  human.model.follower_share:
    distribution: uniform
    low: 0.2
    high: 0.45
    range: [0.0, 0.5]
    choice: >-
      The share of the input a following person supplies; below the robot's
      p = 0.5, above which a delayed follower with a mirroring robot is
      unstable.
  human.model.force_noise_N:
    distribution: lognormal
    median: 0.1
    sigma: 0.5
    range: [0.02, 0.5]
    choice: >-
      Tremor and drift of a held force, of the order of 0.1 N.
