"""The show: a cue list of takes (and sounds) for one or more figures, run from GO.

`driver.show.showfile` reads a show file (`load_show`); `driver.show.plan` loads what it
names and checks the cues against the figures (lengths, poses, bumpless ramps);
`driver.show.run` runs it on the live loop (a show source per layer, the show's
observer handling ``go``, ``back`` and ``stop``). The format: docs/show.md.
"""

from driver.show.showfile import Cue, LiveLayer, Show, ShowError, ShowFigure, Takes, load_show

__all__ = ["Cue", "LiveLayer", "Show", "ShowError", "ShowFigure", "Takes", "load_show"]
