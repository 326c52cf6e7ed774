"""Monte Carlo campaigns: many lockstep flights over sampled uncertainties (``hexlink campaign``).

- :mod:`sitl.campaign.spec` — the spec file (pydantic, frozen; ConfigError naming the field)
- :mod:`sitl.campaign.script` — missions: the standard one or a TOML file of timed events
- :mod:`sitl.campaign.sampling` — run seeds and sampled parameters from (campaign seed, index)
- :mod:`sitl.campaign.channel` — feedback delay and loss between the plant and the daemon
- :mod:`sitl.campaign.flight` — ``fly(run) -> RunResult``: one flight
- :mod:`sitl.campaign.evaluate` — metrics, crash detection, pass/fail
- :mod:`sitl.campaign.engine` — serial, local processes, Dask distributed
- :mod:`sitl.campaign.table` — the run table (CSV, appended per run; resume)
- :mod:`sitl.campaign.report` — summary (terminal, Markdown), plots
- :mod:`sitl.campaign.cli` — ``hexlink campaign``
"""
