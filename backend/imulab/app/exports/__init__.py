"""Exports: the signed reference JSON and the formats vehicles consume (issue 8).

:mod:`.thermal` registers the thermal writers with :mod:`.formats` when the
package is first imported, so every importer of :mod:`.formats` finds them
(:mod:`.formats` itself never imports :mod:`.thermal`: no import cycle).
"""

from . import thermal as _thermal  # noqa: F401  (routes kind "thermal" to its renderers)
