"""Evaluator of the impostor worker in test_farm_acl: a result from it would be recognisable."""


def score(ctx: object) -> float:
    return 0.0
