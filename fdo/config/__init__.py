"""Scenario files and the offline design they feed: schema and loader, generator, TOML writer,
and the plan every process loads (:mod:`fdo.config.design`)."""
