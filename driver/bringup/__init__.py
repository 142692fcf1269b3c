"""Bring-up: find servos on a port (`scan`), give each its id and baud rate (`setup`),
measure zero, direction and limits by hand (`calibrate`), write a profile skeleton
(`skeleton`), and take a LeRobot calibration file (`lerobot`). Profile edits go
through `edit`: only the keys a command owns change, comments and layout stay, a
diff is shown and the file is replaced atomically.

`line.Line` is the one place that talks to a port with no profile behind it; it
uses the bus backends' own SDK adapters (driver.bus) and register tables
(driver.protocols)."""
