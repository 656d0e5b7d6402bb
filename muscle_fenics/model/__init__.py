"""What a scene describes, independent of any mesh: the muscle, its tendon, fiber
architectures, surfaces."""
