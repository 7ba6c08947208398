"""The visual frontend: camera models, the KLT tracker, laser motion compensation."""
