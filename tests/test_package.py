"""The package's lazy public names all resolve."""
def test_every_public_name_of_the_package_resolves():
    import torchins

    names = [n for n in dir(torchins) if not n.startswith("_")]
    assert {"monte_carlo", "Trajectory", "ImuModel", "calibration", "AR1"} <= set(names)
    for n in names:
        assert getattr(torchins, n) is not None
