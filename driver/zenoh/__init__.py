"""Figures, performers and shows on several hosts over Zenoh (docs/hosts.md).

`hosts`: the config and the shared session; `wire`: key expressions and payloads;
`estop`: the e-stops every ``--zenoh`` run honours; `publisher`: the loop observer that
publishes a figure's joints, status and events; `run`: what a command's ``--zenoh``
adds to its run. The ``zenoh`` input source is `driver.input.sources.zenoh`.
"""
