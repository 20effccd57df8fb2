"""Design description: particles, materials, design files."""
