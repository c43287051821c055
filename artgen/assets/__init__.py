"""Articulated assets: PartNet-Mobility loading, kinematics, procedural objects, textures."""
from artgen.assets.articulated import ArticulatedObject, Joint, Link, MeshPart
from artgen.assets.loading import load
from artgen.assets.partnet import load_object
from artgen.assets.procedural import generate
from artgen.assets.specs import ObjectSpec, builtin_specs, load_spec
from artgen.assets.textures import TextureBank, procedural_texture

__all__ = ["ArticulatedObject", "Joint", "Link", "MeshPart", "load", "load_object",
           "generate", "ObjectSpec", "builtin_specs", "load_spec", "TextureBank",
           "procedural_texture"]
