"""The board's zenoh router: every service finds the others through it (ARCHITECTURE §2)."""
