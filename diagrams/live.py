"""Live mode: a person plays the human in the Meshcat page (``cotransport run --live``).

:func:`play` prints the page's URL and waits for a browser to connect, then
for Start (button, or Enter). The run then goes in real time: the person
pushes the object with the keys (W/S, A/D, R/F along world x, y, z; Q/E
about its yaw axis), the sliders or a gamepad (:class:`LiveHuman`); the page
shows trust alpha, the mode and the human's force (the trust bar, the robot
arrow's colour and read-only gauges, see ``drawing``). Pause (P) stops the
clock, Reset (Backspace) puts everything back to the start with a new seed,
Quit (Esc) or Ctrl-C ends the run; at the target the robot holds the object
and the run waits. On quit it writes what was played: ``log.csv``,
``summary.json`` (under ``live``: the simulated times of the resets and the
wall time from Start to Quit, pauses included) and ``meshcat.html``.
"""

from __future__ import annotations

import copy
import time

from cotransport.diagrams.run import LOCAL_HOST, finish_run, frame_scene, make_meshcat, prepare_run, write_run

START, PAUSE, RESET, QUIT = "Start (Enter)", "Pause (P)", "Reset (Backspace)", "Quit (Esc)"
CONTROLS = ((START, "Enter"), (PAUSE, "KeyP"), (RESET, "Backspace"), (QUIT, "Escape"))
_POLL_S = 0.05


def play(scenario, out_dir, host: str = LOCAL_HOST, announce=print, meshcat=None):
    """Run ``scenario`` (its human the live one) as a game; returns the RunResult
    of everything played, written to ``out_dir``."""
    scenario = copy.deepcopy(scenario)
    scenario.simulation.stop_at_target = False  # at the target it waits for the person
    scenario.simulation.stall_timeout_s = 0.0
    meshcat = meshcat or make_meshcat(host)
    frame_scene(meshcat, scenario)
    for name, key in CONTROLS:
        meshcat.AddButton(name, key)
    run = prepare_run(scenario, meshcat=meshcat, realtime_rate=1.0)
    human = run.transport.GetSubsystemByName("human")
    clicks = meshcat.GetButtonClicks
    announce(f"Meshcat: {meshcat.web_url()} (open it in a browser; waiting for it to connect, Ctrl-C quits)")
    resets, seed = [], int(scenario.simulation.seed)
    started, started_at = False, time.monotonic()
    try:
        while meshcat.GetNumActiveConnections() == 0:
            time.sleep(_POLL_S)
        announce("connected: Start (Enter) begins; W/S, A/D, R/F push along x, y, z and Q/E turn; "
                 "P pauses, Backspace resets, Esc quits")
        while clicks(START) == 0 and clicks(QUIT) == 0:
            time.sleep(_POLL_S)
        meshcat.StartRecording(set_visualizations_while_recording=True)
        run.start()
        started, started_at = True, time.monotonic()
        Ts = scenario.controller.time_step
        pauses, reset_clicks = clicks(PAUSE), clicks(RESET)
        paused = False
        while clicks(QUIT) == 0:
            if clicks(PAUSE) != pauses:
                pauses, paused = clicks(PAUSE), not paused
                run.simulator.ResetStatistics()  # real time is paced again from here, no catching up
            if clicks(RESET) != reset_clicks:
                reset_clicks, seed = clicks(RESET), seed + 1
                resets.append(round(run.context.get_time(), 6))
                run.reset(seed)
                human.sync_keys(human.GetMyMutableContextFromRoot(run.context))
            if paused:
                time.sleep(_POLL_S)
                continue
            if not run.advance(run.context.get_time() + Ts):
                break  # the run ended (an error, or the object left the workspace)
    except KeyboardInterrupt:
        pass
    finally:
        if started:
            meshcat.StopRecording()
            meshcat.PublishRecording()
    result = finish_run(run)
    result.summary["live"] = {"resets_at_s": resets, "started": started,
                              "played_wall_s": time.monotonic() - started_at if started else 0.0}
    write_run(result, out_dir, meshcat if started else None)
    return result
