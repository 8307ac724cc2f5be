"""The chaser's guidance, navigation and control: filter, guidance laws, control, thrusters."""
