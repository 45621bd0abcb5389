name: protograsps
