"""The controller's design: the LQ servo (Riccati or LMI) and the disturbance observer, continuous
and discrete, cached by their inputs, and as python-control systems with the loop margins.
Imports `model` and the base modules."""
