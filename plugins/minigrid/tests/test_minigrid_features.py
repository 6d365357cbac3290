import pytest
from minigrid_grids import make_state
from pcf_minigrid import features as F
from pcf_minigrid import library

from pcframework.errors import DomainError

AROUND_WALL = [
    "#######",
    "#A#..G#",
    "#.#.#.#",
    "#.....#",
    "#######",
]


def test_bfs_goes_around_a_wall():
    s = make_state(AROUND_WALL)
    # (1,1) down to (1,3), right to (5,3), up to (5,1): 2 + 4 + 2 = 8 moves
    assert F.path_distance(s, (5, 1), "open") == 8
    assert F.manhattan(s["agent_pos"], (5, 1)) == 4
    assert F.path_distance(s, (1, 1)) == 0
    assert F.path_distance_between(s, (3, 1), (5, 1), "open") == 2  # along the top row
    assert F.path_distance_between(s, (3, 2), (5, 2), "open") == 4  # (3,2) down, across, up
    assert F.distance_to_nearest(s, "goal") == 8
    assert F.is_reachable(s, (5, 1), "open")


@pytest.mark.parametrize(
    ("door", "mode", "expected"),
    [
        ("D", "open", 21),  # closed door blocks when only open cells count; 21 = 7 * 3
        ("D", "unlocked", 4),
        ("D", "any_door", 4),
        ("L", "unlocked", 21),  # locked door blocks unless mode allows locked doors
        ("L", "any_door", 4),
        ("L", "no_objects", 4),
        ("O", "open", 4),
    ],
)
def test_bfs_through_closed_and_locked_doors(door, mode, expected):
    s = make_state(["#######", f"#A.{door}.G#", "#######"])
    assert F.path_distance(s, (5, 1), mode) == expected
    assert F.is_reachable(s, (5, 1), mode) == (expected < 21)
    # the door cell itself is a valid target in every mode: two moves to stand in it
    assert F.path_distance(s, (3, 1), mode) == 2


def test_objects_block_unless_mode_no_objects():
    s = make_state(["#######", "#A.K.G#", "#######"])
    assert F.path_distance(s, (5, 1), "any_door") == 21
    assert F.path_distance(s, (5, 1), "no_objects") == 4
    assert F.path_distance(s, (3, 1), "open") == 2  # the key cell itself is reachable
    s = make_state(["#######", "#A.~.G#", "#######"])
    assert F.path_distance(s, (5, 1), "no_objects") == 21  # lava always blocks


def test_unknown_mode_is_a_domain_error():
    s = make_state(AROUND_WALL)
    with pytest.raises(DomainError, match="unknown path mode 'fly'"):
        F.path_distance(s, (5, 1), "fly")


def test_distance_cache_hits_and_is_invalidated_when_a_door_opens():
    F.cache_clear()
    closed = make_state(["#######", "#A.D.G#", "#######"])
    assert F.path_distance(closed, (5, 1), "open") == 21
    info = F.cache_info()["distance"]
    assert (info.hits, info.misses) == (0, 1)
    # same layout, agent elsewhere: the cached map is reused
    moved = make_state(["#######", "#.AD.G#", "#######"])
    assert F.path_distance(moved, (5, 1), "open") == 21
    assert F.path_distance(closed, (5, 1), "open") == 21
    info = F.cache_info()["distance"]
    assert (info.hits, info.misses) == (2, 1)
    # the door opens: new layout key, new map, new answer
    opened = make_state(["#######", "#A.O.G#", "#######"])
    assert opened["layout_key"] != closed["layout_key"]
    assert F.path_distance(opened, (5, 1), "open") == 4
    info = F.cache_info()["distance"]
    assert (info.hits, info.misses) == (2, 2)
    # a different mode is a different cache entry
    assert F.path_distance(closed, (5, 1), "unlocked") == 4
    assert F.cache_info()["distance"].misses == 3


def test_cache_keys_on_content_not_on_the_layout_key_field():
    a = make_state(["#######", "#A.D.G#", "#######"])
    b = make_state(["#######", "#A.O.G#", "#######"])
    b["layout_key"] = a["layout_key"]  # a lying key must not fetch the wrong map
    assert F.path_distance(a, (5, 1), "open") == 21
    assert F.path_distance(b, (5, 1), "open") == 4


def test_object_and_door_queries():
    s = make_state(["#########", "#A.K#.B.#", "#..X#.G.#", "#...L...#", "#########"])
    assert [o["type"] for o in F.find_objects(s)] == ["key", "ball", "box", "goal", "door"]
    assert F.find_object(s, "key")["pos"] == (3, 1)
    assert F.find_object(s, "key", "red") is None
    assert [o["pos"] for o in F.find_objects(s, "door")] == [(4, 3)]
    assert F.is_door_locked(s) and not F.is_door_open(s)
    assert F.is_door_locked(s, "yellow") and not F.is_door_locked(s, "red")
    assert F.count_open_doors(s) == 0
    assert F.object_at(s, (3, 2))["type"] == "box"
    assert F.object_at(s, (2, 2)) is None
    assert F.cell_type(s, (4, 1)) == "wall"
    assert F.cell_type(s, (4, 3)) == "door"
    assert F.cell_type(s, (-1, 0)) == "wall"
    assert F.mission_color(s, "ball") == "blue"
    assert F.mission_object(s, "ball")["pos"] == (6, 1)
    assert F.mission_object(s, "key") is None
    assert F.nearest_object(s, "key")["pos"] == (3, 1)


def test_carrying():
    s = make_state(["#####", "#A..#", "#####"], carrying={"type": "key", "color": "red"})
    assert F.is_carrying(s)
    assert F.is_carrying(s, "key")
    assert F.is_carrying(s, "key", "red")
    assert not F.is_carrying(s, "key", "blue")
    assert not F.is_carrying(s, "ball")
    assert not F.is_carrying(make_state(["#####", "#A..#", "#####"]))
    # nothing on the grid: the distance is the documented width * height
    assert F.distance_to_nearest(s, "key") == 15


def test_rooms():
    rows = ["#########", "#A..#...#", "#...D...#", "#...#...#", "#########"]
    s = make_state(rows)
    assert F.room_count(s) == 2
    assert F.room_of(s, (1, 1)) == 0
    assert F.room_of(s, (6, 2)) == 1
    assert F.room_of(s, (4, 2)) == -1  # door
    assert F.room_of(s, (0, 0)) == -1  # wall
    assert F.current_room(s) == 0
    # a gap in the wall joins the two areas into one room
    gap = make_state(["#########", "#A..#...#", "#.......#", "#...#...#", "#########"])
    assert F.room_count(gap) == 1
    # open space outside all walls is not a room
    outside = make_state(["........", ".#####..", ".#A..#..", ".#####..", "........"])
    assert F.room_count(outside) == 1
    assert F.room_of(outside, (0, 0)) == -1


def test_facing_and_adjacency():
    s = make_state(["#####", "#AK.#", "#...#", "#####"], agent_dir=0)
    assert F.front_pos(s) == (2, 1)
    assert F.is_facing(s, (2, 1))
    assert F.facing_object(s)["type"] == "key"
    down = make_state(["#####", "#AK.#", "#...#", "#####"], agent_dir=1)
    assert F.front_pos(down) == (1, 2)
    assert F.facing_object(down) is None
    assert F.is_adjacent((1, 1), (1, 2))
    assert not F.is_adjacent((1, 1), (2, 2))
    assert not F.is_adjacent((1, 1), (1, 1))


def test_library_lists_every_helper_with_docs_and_hints():
    lib = library()
    described = {d["name"]: d for d in lib.describe()}
    assert set(described) == {fn.__name__ for fn in F.HELPERS}
    for d in described.values():
        assert d["signature"].startswith(d["name"] + "(")
        assert "->" in d["signature"]
        assert len(d["doc"]) > 30
    assert described["path_distance"]["signature"] == (
        "path_distance(state: dict, target: tuple, mode: str = 'unlocked') -> int"
    )
