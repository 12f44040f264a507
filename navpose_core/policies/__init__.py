"""navpose's built-in navigation policies: ``gd``, ``bc``, ``dagger`` (registered as entry points)."""
