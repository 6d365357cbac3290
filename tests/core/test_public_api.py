import pcframework


def test_all_is_sorted_and_complete():
    names = pcframework.__all__
    assert names == sorted(names)
    public = {
        name
        for name, value in vars(pcframework).items()
        if not name.startswith("_") and not isinstance(value, type(pcframework))
    } - {"TYPE_CHECKING", "Any", "annotations"}
    assert public | {"__version__"} == set(names)


def test_every_exception_derives_from_pcferror():
    from pcframework import errors

    for name in errors.__all__:
        assert issubclass(getattr(errors, name), pcframework.PcfError)


def test_unknown_task_says_did_you_mean():
    import pytest

    with pytest.raises(pcframework.RegistryError) as info:
        pcframework.get_task("minigrid/doorkey-8x9")
    assert "did you mean 'minigrid/doorkey-8x8'" in str(info.value)
