"""Zenoh for spatialkey (docs/hosts.md): what every user of the network shares.

`hosts`: the config and the shared session; `wire`: key expressions and payloads;
`estop`: the e-stops every ``--zenoh`` run honours. It imports nothing of the loop or
the inputs, so both can use it: the ``zenoh`` input source is
`driver.input.sources.zenoh`, the figure's publisher and a command's ``--zenoh`` are
`driver.hosts`.
"""
