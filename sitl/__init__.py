"""hexlink-sitl: the bundled simulator (plant, MAVLink endpoint, CLI)."""
