"""The scene and the options: settings fields, the schema's sections, the scene reader, the plan."""
