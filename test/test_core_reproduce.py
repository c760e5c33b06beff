"""The reproduce tool's JSON output (the quick S-bend run, in-process)."""

import json

from snake_path_follower.tools import reproduce

FIELDS = ('tip_deviation_mm', 'envelope_width_mm', 'max_rotation_deg', 'iterations', 'steps',
          'time_per_step_ms')


def test_json_has_every_field(capsys):
    assert reproduce.main(['--json', '--quick', '--scenario', 's_bend']) == 0
    result = json.loads(capsys.readouterr().out)
    methods = result['scenarios']['s_bend']['methods']
    assert set(methods) == {'plain', 'plain_proportional', 'triangle', 'proportional'}
    for figures in methods.values():
        for field in FIELDS:
            assert isinstance(figures[field], (int, float)), field
        assert figures['stop_reason'] == 'end of path'
    assert methods['triangle']['max_rotation_deg'] <= 30.0
    assert methods['plain']['max_rotation_deg'] > 35.9
    assert methods['triangle']['paper']['iterations'] == 305
    sweep = result['tolerance_sweep']
    assert [row['tolerance_deg'] for row in sweep] == [1.0, 0.1, 0.01]
    assert sweep[0]['iterations'] < sweep[-1]['iterations']


def test_table_shows_paper_beside_ours(capsys):
    assert reproduce.main(['--quick', '--scenario', 's_bend']) == 0
    text = capsys.readouterr().out
    assert 'paper / ours' in text
    assert '35.92 / 35.92' in text
    assert 'Table 4' in text
