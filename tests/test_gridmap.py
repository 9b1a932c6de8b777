"""The map loader: the paper map loads with the right layout; every malformed map is refused with a
message that names file:line:column."""

from __future__ import annotations

import numpy as np
import pytest

from prospective_repair.core.gridmap import Action, load_map, MapError, parse_map

from conftest import DOOR_MAP


def test_paper_map_layout(paper_map):
    g = paper_map
    assert (g.width, g.height) == (30, 30)
    assert g.n_cells == 900
    assert g.n_doors == 6
    assert g.door_labels == ('1', '2', '3', '4', '5', '6')
    assert g.xy(g.start) == (1, 1)
    assert g.xy(g.goal) == (28, 28)
    assert g.rows[1][1] == 'S' and g.rows[28][28] == 'G'
    # Each door index k sits on digit k+1, its button on letter 'a'+k.
    for k, (door, button) in enumerate(zip(g.door_cells, g.button_cells)):
        dx, dy = g.xy(door)
        bx, by = g.xy(button)
        assert g.rows[dy][dx] == str(k + 1)
        assert g.rows[by][bx] == 'abcdef'[k]
        assert g.door_of[door] == k and g.button_of[button] == k
    assert (g.door_of >= 0).sum() == 6 and (g.button_of >= 0).sum() == 6
    assert g.passable.sum() == sum(len(row) - row.count('#') for row in g.rows)
    # Border cells are walls, so every move from the start stays on the map.
    assert not g.passable[:30].any() and not g.passable[-30:].any()


def test_move_table_respects_walls_and_edges(door_map):
    g = door_map
    s = g.start  # (1, 1): wall above and to the left
    assert g.move[s, Action.UP] == s
    assert g.move[s, Action.LEFT] == s
    assert g.xy(int(g.move[s, Action.RIGHT])) == (2, 1)
    assert g.xy(int(g.move[s, Action.DOWN])) == (1, 2)
    # Doors count as passable in the move table; the dynamics block closed ones.
    left_of_door = g.cell(3, 2)
    assert g.move[left_of_door, Action.RIGHT] == g.door_cells[0]
    # A corner wall cell (never entered) maps to itself for moves off the map.
    assert g.move[0, Action.UP] == 0 and g.move[0, Action.LEFT] == 0
    assert g.move.dtype == np.int32 and g.move.shape == (g.n_cells, 4)


def test_render_ascii_marks_robot_and_open_doors(door_map):
    text = door_map.render_ascii(robot=door_map.cell(2, 1), closed_mask=0)
    rows = text.splitlines()
    assert rows[1] == '#SR.#..#'
    assert rows[2] == '#..._.G#'  # door 1 open is drawn as '_'
    assert door_map.render_ascii(closed_mask=1).splitlines()[2] == '#...1.G#'


def _expect(path, line: int, col: int, phrase: str):
    with pytest.raises(MapError) as err:
        load_map(path)
    msg = str(err.value)
    assert msg.startswith(f'{path}:{line}:{col}: '), msg
    assert phrase in msg, msg
    assert '\n' not in msg
    return msg


GOOD = DOOR_MAP.splitlines()


def _variant(row: int, col: int, ch: str) -> str:
    """DOOR_MAP with the character at 1-based (line, column) replaced."""
    rows = list(GOOD)
    r = rows[row - 1]
    rows[row - 1] = r[:col - 1] + ch + r[col:]
    return '\n'.join(rows) + '\n'


def test_good_variant_helper_loads(write_file):
    assert load_map(write_file('ok.txt', _variant(2, 3, '.'))).n_doors == 1


def test_unknown_character(write_file):
    path = write_file('m.txt', _variant(3, 3, 'x'))
    msg = _expect(path, 3, 3, "unknown character 'x'")
    assert 'expected one of' in msg


def test_unknown_character_tab(write_file):
    _expect(write_file('m.txt', _variant(4, 6, '\t')), 4, 6, 'unknown character')


def test_ragged_row_short(write_file):
    rows = list(GOOD)
    rows[2] = rows[2][:-2]  # 6 characters instead of 8
    _expect(write_file('m.txt', '\n'.join(rows) + '\n'), 3, 7, 'ragged row: 6 characters')


def test_ragged_row_long(write_file):
    rows = list(GOOD)
    rows[3] = rows[3] + '#'
    _expect(write_file('m.txt', '\n'.join(rows) + '\n'), 4, 9, 'ragged row: 9 characters')


def test_missing_start(write_file):
    _expect(write_file('m.txt', _variant(2, 2, '.')), 1, 1, 'missing start S')


def test_repeated_start(write_file):
    msg = _expect(write_file('m.txt', _variant(4, 3, 'S')), 4, 3, 'repeated start S')
    assert 'first at' in msg and msg.endswith(':2:2)')


def test_missing_goal(write_file):
    _expect(write_file('m.txt', _variant(3, 7, '.')), 1, 1, 'missing goal G')


def test_repeated_goal(write_file):
    msg = _expect(write_file('m.txt', _variant(2, 7, 'G')), 3, 7, 'repeated goal G')
    assert msg.endswith(':2:7)')  # the first G (row order) is at line 2 here


def test_door_without_button(write_file):
    _expect(write_file('m.txt', _variant(4, 7, '2')), 4, 7, "door '2' has no button 'b'")


def test_button_without_door(write_file):
    _expect(write_file('m.txt', _variant(2, 3, 'c')), 2, 3, "button 'c' has no door '3'")


def test_repeated_door(write_file):
    _expect(write_file('m.txt', _variant(4, 7, '1')), 4, 7, "repeated door '1'")


def test_unreachable_goal(write_file):
    text = '\n'.join([
        '#######',
        '#S.#..#',
        '#..#.G#',
        '#######',
    ]) + '\n'
    msg = _expect(write_file('m.txt', text), 3, 6, 'goal G is unreachable')
    assert ':2:2' in msg  # names the start too


def test_goal_behind_a_door_is_reachable(write_file):
    # Reachability is judged with every door open: the door map's goal is behind door 1.
    assert load_map(write_file('m.txt', DOOR_MAP)).n_doors == 1


def test_empty_map(write_file):
    _expect(write_file('m.txt', '\n\n'), 1, 1, 'empty map')


def test_missing_file(tmp_path):
    path = tmp_path / 'nope.txt'
    with pytest.raises(MapError) as err:
        load_map(path)
    assert str(err.value).startswith(f'{path}: cannot read map')


def test_unreadable_file_directory(tmp_path):
    with pytest.raises(MapError) as err:
        load_map(tmp_path)
    assert str(err.value).startswith(f'{tmp_path}: cannot read map')


def test_not_utf8_names_line_and_column(write_file):
    _expect(write_file('m.bin', b'#S\xff#\n'), 1, 3, 'not UTF-8 text (byte 0xff)')
    # Columns count characters, not bytes, and a byte-order mark is not a column.
    text = DOOR_MAP.encode().replace(b'#...1.G#', '#\u00e9..1.G#'.encode() + b'\xfe', 1)
    _expect(write_file('m2.bin', b'\xef\xbb\xbf' + text), 3, 9, 'byte 0xfe')


def test_byte_order_mark_is_accepted(write_file):
    assert load_map(write_file('bom.txt', b'\xef\xbb\xbf' + DOOR_MAP.encode())).n_doors == 1


def test_blank_line_inside_or_before_the_map(write_file):
    rows = list(GOOD)
    _expect(write_file('m.txt', '\n'.join(rows[:2] + [''] + rows[2:]) + '\n'), 3, 1,
            'blank line inside the map')
    _expect(write_file('m2.txt', '\n' + DOOR_MAP), 1, 1, 'blank line inside the map')


def test_only_newline_ends_a_line(write_file):
    # str.splitlines would split at a form feed and shift every later line number.
    _expect(write_file('m.txt', _variant(3, 2, '\x0c')), 3, 2, "unknown character '\\x0c'")
    _expect(write_file('m2.txt', DOOR_MAP.replace('\n', '\r')), 1, 9, "unknown character '\\r'")


def test_parse_map_names_the_source():
    with pytest.raises(MapError, match=r'^inline:1:1: missing start S'):
        parse_map('#G#\n', name='inline')


def test_trailing_blank_lines_and_crlf_are_accepted():
    g = parse_map(DOOR_MAP.replace('\n', '\r\n') + '\r\n\r\n', name='crlf')
    assert (g.width, g.height) == (8, 5)
