"""The swap-cubes task itself: world rules, the event vocabulary, decisions and observations. Imports no other layer."""
