"""Infrastructure every room uses: errors, registries, the key schema, TOML reading,
output folders written atomically, progress output."""
