"""Small shared helpers (resolvers, atomic writes, seeding)."""
