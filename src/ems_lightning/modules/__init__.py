"""LightningModules, one per network (RootFinder, OriPredictor, FiberEnder and their variants)."""
