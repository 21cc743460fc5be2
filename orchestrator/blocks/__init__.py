"""The discrete-time blocks the master runs at the sample time: servo, observer, compensation,
amplifier limit, sensor, and the time signals (references, disturbances, excitations).
Imports `controller`, `model` and the base modules."""
