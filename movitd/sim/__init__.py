"""The simulated MoViT scene: a crawling infant wearing bracelets, and a camera model that renders it.

`scene` moves the body and limbs (the dissertation's 2-link limb model) and knows the true poses;
`render` turns a scene instant into the image an OV5647 would have taken of it; `background`
builds the cluttered surroundings once per camera; `scenarios` names the hard cases benches use.
"""

from .scene import Scene, SceneState, SceneTruth

__all__ = ["Scene", "SceneState", "SceneTruth"]
