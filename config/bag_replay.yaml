# bag_replay parameters, the node's defaults (bag has none: give it, e.g. replay.launch.py bag:=...).
/**:
  ros__parameters:
    rate: 1.0                         # playback speed factor
    loop: false
    start_offset: 0.0                 # s after the first message
    start_paused: false               # true: wait for replay/resume
    delay: 0.0                        # s of wall clock before the first message
    topics: [all]                     # names or patterns ('/camera/rgb/*', 'rgb/*'); [all]
    remap: ['']                       # 'from:=to'
    publish_clock: false
    clock_frequency: 100.0
