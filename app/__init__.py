"""GS4's interactive viewer: a viser server, the SLAM worker thread that feeds it, and the
browser-side scene (chunked splats, keyframe frustums, trajectories) and controls.

Run it with ``gs4-app --data synthetic`` (or ``python -m app``) and open the printed URL.
"""

from app.config import COLOUR_MODES, AppConfig

__all__ = ["AppConfig", "COLOUR_MODES"]
