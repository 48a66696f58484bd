"""Runs recorded and replayed: ``farm run ... --record`` keeps every frame each node processed and
every command sent to the hand and the arm; ``farm replay RUN_FOLDER`` serves those frames again
from real sensor nodes, runs the same controllers on them and compares the commands.

A recorded run's folder holds, beside the usual files::

    record/
      nodes.json                 each node's processing and model at the start of the run
      hand.json                  the hand's limits
      commands.jsonl             every hand and arm command: time_s, device, call, arguments, sent
      frames/<finger>/           processed_images/image_N.png (lossless) + targets.csv
                                 (sensor_image, time_s = capture time, frame_index, trial, phase)
      references/<finger>/<trial>.png   the no-contact reference each trial captured
"""
