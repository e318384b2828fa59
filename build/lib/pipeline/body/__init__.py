"""The digital human and the robots: its definition, anthropometry, marker sets, sides, loads."""
