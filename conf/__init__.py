"""The toolkit's default Hydra configs (Hydra's ``pkg://bag_conf``). Edit the YAML files here, or pass ``--config-dir``."""
