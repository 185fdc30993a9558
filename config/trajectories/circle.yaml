kind: circle
name: circle-r5
center: [25.0, 25.0]
radius: 5.0
speed: 1.0        # m/s, counter-clockwise
phase: -1.5707963267948966   # start at the bottom of the circle, heading +X
