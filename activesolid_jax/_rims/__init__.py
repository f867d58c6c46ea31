"""The rim: its conditions (one family for every domain), its cable and contact, and its diagnosis."""
