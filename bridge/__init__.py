"""Everything that talks to a robot, simulated or real."""
