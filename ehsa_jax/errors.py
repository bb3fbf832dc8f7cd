"""The error of bad user input, shared by the readers of files (`ehsa_jax.io`) and of
configurations (`ehsa_jax.config`), so that neither imports the other for it."""


class ConfigError(ValueError):
    """A configuration value is missing, unknown, of the wrong type or out of range."""
