"""What the modal generation redraws while the engine runs, and how often.

Redrawing every 3D Viewport ten times a second (the whole area: the scene as well as the sidebar)
kept Blender's main thread busy enough that the UI answered about once a second and Esc took
2.4-3.5 s to stop a run the engine stops in 0.07 s. Only the sidebar region shows the progress
bar, so only it is tagged, and only when the shown percentage changes, at most four times a
second. Main thread only (it touches screen data).
"""

TIMER_SECONDS = 0.25  # the modal's timer: a progress bar needs no more, Esc does not wait on it
ESC_WAIT_SECONDS = 0.5  # after Esc, how long the modal waits for the engine to stop before it
# returns to the event loop (the engine checks its cancel flag between layers: ~0.07 s)


def progress_regions(screen):
    """The sidebar ('UI') regions of the 3D Viewports of `screen`: where the MotionCLR tab and
    its progress bar are drawn."""
    if screen is None:
        return []
    return [r for a in screen.areas if a.type == "VIEW_3D" for r in a.regions if r.type == "UI"]


class Throttle:
    """Says when the shown progress changed (whole percents), so a redraw is worth doing."""

    def __init__(self):
        self.shown = None

    def changed(self, fraction):
        percent = int(100 * max(0.0, min(1.0, fraction)))
        if percent == self.shown:
            return False
        self.shown = percent
        return True


def redraw(screen):
    """Tags the progress regions for redraw; returns how many were tagged."""
    regions = progress_regions(screen)
    for region in regions:
        region.tag_redraw()
    return len(regions)
