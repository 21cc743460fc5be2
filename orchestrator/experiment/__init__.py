"""What a scenario becomes: its design and its blocks wired into the master's loop (`build`), and
its run against the plant FMU with its files streamed (`run`). Imports `output`, `config`, `sim`
and the layers below them."""
