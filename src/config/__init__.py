"""Config plumbing shared by the entry points: errors, generic checks, resolvers. Imports nothing from the project."""
