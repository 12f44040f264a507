"""navpose-generator-sprite: an example out-of-tree generator plugin for navpose (entry point ``sprite``)."""

from navpose_sprite.generator import SpriteGenerator

__all__ = ["SpriteGenerator"]
__version__ = "0.1.0"
