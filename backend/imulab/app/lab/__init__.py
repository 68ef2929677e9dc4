"""The lab's own settings: its name, logo, accreditation and signatory on certificates, the
approval policy (four-eyes), and the recalibration intervals that give every unit a due date."""
