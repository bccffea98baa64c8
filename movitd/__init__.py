"""movitd: the MoViT tracking daemon (camera -> detect -> PnP -> reference frame -> sinks)."""

__version__ = "0.1.0"
