"""Point-and-click path teaching on a fused laser/camera scan, in a local web page.

``TeachServer`` (server.py) serves the page for one ``aimm.fusion.FusedScan``; ``path.py`` turns
clicked pixels into a taught surface path and the path into tool poses. Nothing here touches a
device: the ``fused_path`` skill and ``aimm teach-ui`` do the scanning and saving.
"""

from aimm.teach_ui.path import PathError, build_path, pick, tool_poses
from aimm.teach_ui.server import TeachServer

__all__ = ["PathError", "TeachServer", "build_path", "pick", "tool_poses"]
