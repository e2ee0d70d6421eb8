"""The bundled demo study (made by `kneemko demo`)."""
