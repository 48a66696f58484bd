"""Code that runs on the control PC: farm discovery and polling, controllers, adapters, CLI."""
