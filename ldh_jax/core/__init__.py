"""Infrastructure every layer uses: one-line input errors and the CLI wrapper, atomic files, the
compilation cache, and the device mesh of the map axis. Imports nothing else from ldh_jax."""
