"""One typed ``main(cfg, zopts)`` per process role: plant, agent, recorder."""
