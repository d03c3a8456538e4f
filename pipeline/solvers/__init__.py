"""Solver stages: generators that yield Iterates and then one Result (pipeline.stage)."""
