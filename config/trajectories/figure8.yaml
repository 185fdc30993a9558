kind: figure8
name: figure-eight
center: [25.0, 25.0]
size: [8.0, 6.0]   # half-width along X, height along Y, m
period: 40.0       # s per full eight
