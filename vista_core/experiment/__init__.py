"""The score-controlled experiment (the paper's closed loop): does selecting by S make a trained
policy executable? ``subsets`` picks the training sets, ``rollout`` runs a policy in closed loop on
a simulated robot, ``measures`` summarises rollouts with bootstrap intervals, ``report`` writes
the HTML and JSON."""
