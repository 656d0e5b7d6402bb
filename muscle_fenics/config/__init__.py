"""The scene: the schema's sections, the scene reader with its cross-key checks, and the plan
(the scene translated once into the typed objects below it)."""
