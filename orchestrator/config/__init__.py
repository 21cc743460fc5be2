"""The TOML schemas: scenario files (one closed-loop run) and study files (many runs), validated
with messages that name file, key, value and what is allowed, and `--set KEY=VALUE` changes.
Imports `sim` (signal names), `blocks`, `controller`, `model` and the base modules."""
