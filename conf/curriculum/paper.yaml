# The paper's three stages; `overrides` are merged onto conf/stage/<name>.yaml per stage.
name: paper
stages: [I, II, III]
overrides: {}
