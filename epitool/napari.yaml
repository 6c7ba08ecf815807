name: epitool
display_name: epitool
contributions:
  commands:
    - id: epitool.get_reader
      python_name: epitool.napari_plugin:napari_get_reader
      title: Open an epitool analysis folder
    - id: epitool.analyze_layers
      python_name: epitool.napari_plugin:analyze_layers
      title: Run epitool analyze on layers
  readers:
    - command: epitool.get_reader
      filename_patterns: ["*"]
      accepts_directories: true
  widgets:
    - command: epitool.analyze_layers
      display_name: epitool analyze
      autogenerate: true
