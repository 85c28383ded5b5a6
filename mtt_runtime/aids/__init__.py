"""The classical aids beside the network, each switched on by the tracking constant it is named
after: ``camera_zoom`` (sizes follow the background's zoom), ``correlation_filter`` (a filter
learnt online places the centre), ``target_flow`` (the box follows the target's own points)
and ``box_refine`` (the box moves toward a match of the first frame's patch).

``base.Aid`` is the interface, ``registry`` the order they run in, ``chain.AidChain`` what the
tracker calls, ``background`` the motion they share; ``peak`` is a helper two of them use.
"""

from .base import Aid, AidState, AidTarget
from .chain import AidChain, AidFrame
from .registry import active_aids

__all__ = ["Aid", "AidChain", "AidFrame", "AidState", "AidTarget", "active_aids"]
