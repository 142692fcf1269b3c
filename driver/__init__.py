"""The rig: profiles, kinematics, safety, bus backends, HID input, the live loop, teach, the CLI.

`driver` may import `spatialkey`, the vendor SDKs, pyserial and hidapi. Only the
composition roots (`driver.cli`, `driver.bench`) start the simulator from `sim`;
the rest of `driver` never imports it, so it runs the same on real buses.
"""

def __getattr__(name: str):
    # `__version__` is looked up when asked for: importlib.metadata is a fair share of the
    # time before `spatialkey` can catch a Ctrl-C (`driver.cli.main`).
    if name != "__version__":
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("spatialkey")
    except PackageNotFoundError:  # run from a source tree that was never installed
        return "unknown"
