"""Tools over the runtime layers: the headless runner, the live-graph runner, check, replay, figures,
benchmarks and the safety campaign.  Nothing below imports them."""
