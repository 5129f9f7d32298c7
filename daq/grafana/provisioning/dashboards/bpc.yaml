# Grafana dashboard provisioning: loads every dashboard JSON in `path`
# (bpc-daqd.json from this folder). Copy to
# /etc/grafana/provisioning/dashboards/ and point `path` at a folder holding
# daq/grafana/bpc-daqd.json (a checkout, or a copy/mount of that file).
apiVersion: 1

providers:
  - name: bpc
    orgId: 1
    folder: BPC
    type: file
    disableDeletion: false
    allowUiUpdates: true
    updateIntervalSeconds: 30
    options:
      path: /var/lib/grafana/dashboards/bpc
      foldersFromFilesStructure: false
