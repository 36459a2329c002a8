"""CAD index: catalog -> voxel cache -> embedding cache -> FAISS index, persisted atomically.

Public surface (import from the modules; this package file stays light so that
``cadret --help`` never imports FAISS or torch):

- ``index.hashing``: ``sha256_file``, ``FileHasher`` (content hashes memoised by stat).
- ``index.voxel_cache``: ``VoxelCache``, ``CadVoxels`` (voxels keyed by mesh content + GridSpec).
- ``index.embeddings``: ``EmbeddingCache`` (embeddings keyed by checkpoint hash + voxel key).
- ``index.faiss_index``: ``CadIndex`` (FAISS-like ``search`` with filters), ``CadRecord``.
- ``index.store``: ``IndexStore``, ``Manifest``, ``IndexMismatchError``, ``IndexCorruptError``.
- ``index.build``: ``build_index``, ``load_or_build``, ``BuildResult``.
"""
