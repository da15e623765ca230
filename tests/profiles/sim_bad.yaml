name: sim_bad
origin: {lat_deg: 39.9, lon_deg: 32.8}
vehicles:
  - {sysid: 1, role: relay, kind: submarine}
